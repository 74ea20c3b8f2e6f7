"""The README's quick example runs as printed."""

import pathlib
import re


def test_readme_quick_example_runs():
    text = (pathlib.Path(__file__).parents[1] / "README.md").read_text()
    block = re.search(r"## Quick example\n\n```python\n(.*?)```", text, re.S).group(1)
    scope: dict = {}
    exec(compile(block, "README.md", "exec"), scope)
    assert scope["info"]["state"].shape == (1024, 3)
    assert scope["done"] and scope["controller"].u_max == 0.5 and scope["controller"].uses_curvature
    assert scope["env_kwargs"]["estimate_curvature"] and scope["info"]["curvature_estimate"].shape == (1024,)
