"""Re-export of :mod:`controllers.references`, the one home of the reference signals (kept for old imports).

``Regulate``, ``Step`` and ``Sinusoid`` are the former names of ``ConstantReference``, ``StepReference`` and
``SinusoidReference``.
"""

from controllers.references import (
    REFERENCES,
    ConstantReference,
    SinusoidReference,
    StepReference,
    evaluate_reference,
    make_reference,
)

Regulate, Step, Sinusoid = ConstantReference, StepReference, SinusoidReference

__all__ = ["REFERENCES", "ConstantReference", "SinusoidReference", "StepReference", "evaluate_reference",
           "make_reference", "Regulate", "Step", "Sinusoid"]
