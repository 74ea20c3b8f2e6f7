"""A study row as a small declarative record: :class:`Row` (filter, its options, curvature estimation, the
controller and whether it gets the estimated curvature), which the studies turn into rollout calls
(:mod:`needle_gym.studies.sweeps`, :mod:`needle_gym.studies.closed_loop`)."""

from __future__ import annotations

from dataclasses import asdict, dataclass

__all__ = ["CONTROLLERS", "Row", "STACK_ROW", "stack_row"]

#: controller kinds of a :class:`Row`: ``"fl"`` is feedback linearisation at its default gains; ``"tuned-fl"`` and
#: ``"bounded-fl"`` the tuned FL and the tuned curvature-limit-aware FL of :mod:`needle_gym.studies.tuning`, with
#: the gains of the comparison setting that is the row's scenario, else paper-table3's
#: (:func:`~needle_gym.studies.tuning.setting_for_scenario`); ``"mpc"`` :class:`needle_gym.controllers.MPC` with that
#: setting's validated departures (:func:`~needle_gym.studies.mpc_eval.mpc_for_setting`); ``"recommended"`` the
#: controller of :func:`needle_gym.recommended` (one gain set for every scenario), see :func:`stack_row`.
CONTROLLERS = ("fl", "tuned-fl", "bounded-fl", "mpc", "recommended")
#: the name of the recommended stack's row in every table
STACK_ROW = "recommended"


@dataclass(frozen=True)
class Row:
    """One row of a study, declared.

    Attributes:
        name: the label in the tables.
        filter: a preset of :func:`needle_gym.filters.list_filters`, or None (the controller gets the true state).
        filter_options: options of the env's filter (:mod:`needle_gym.estimation.estimator`) as ``(key, value)`` pairs
            (a dict is accepted and frozen).
        estimate_curvature: the filter estimates k' (the augmented model).
        controller: one of :data:`CONTROLLERS`.
        curvature_feedback: the controller gets a curvature at call time: with a filter the estimated one
            (certainty equivalence; needs ``estimate_curvature``), without one the plant's true k' (the oracle
            of a known curvature, :func:`~needle_gym.studies.rollout.rollout`).
    """

    name: str
    filter: str | None = None
    filter_options: tuple = ()
    estimate_curvature: bool = False
    controller: str = "fl"
    curvature_feedback: bool = False

    def __post_init__(self):
        from needle_gym import filters

        if isinstance(self.filter_options, dict):
            object.__setattr__(self, "filter_options", tuple(sorted(self.filter_options.items())))
        if self.filter is not None and self.filter not in filters.list_filters():
            raise ValueError(f"filter must be None or one of {filters.list_filters()}, got filter={self.filter!r}")
        if self.controller not in CONTROLLERS:
            raise ValueError(f"controller must be one of {CONTROLLERS}, got controller={self.controller!r}")
        if self.filter is None and (self.estimate_curvature or self.filter_options):
            raise ValueError(f"row {self.name!r}: estimate_curvature and filter_options need a filter, got "
                             f"filter=None")
        if self.curvature_feedback and self.filter is not None and not self.estimate_curvature:
            raise ValueError(f"row {self.name!r}: curvature_feedback=True with a filter needs estimate_curvature=True")

    @property
    def options(self) -> dict | None:
        return dict(self.filter_options) or None

    def make_controller(self, scenario=None, u_max: float | None = None):
        """The row's controller; the tuned kinds take the gains tuned for ``scenario`` (a name or a Scenario);
        ``"recommended"`` the stack's for ``u_max`` (default the env's default), the same for every scenario."""
        from needle_gym.controllers import DEFAULT_U_MAX, FeedbackLinearization

        if self.controller == "fl":
            return FeedbackLinearization()
        if self.controller == "recommended":
            from needle_gym.stack import recommended

            return recommended(DEFAULT_U_MAX if u_max is None else u_max)[1]
        from needle_gym.studies.tuning import setting_for_scenario, tuned_controller

        if self.controller == "mpc":
            from needle_gym.studies.mpc_eval import mpc_for_setting

            return mpc_for_setting(setting_for_scenario(scenario))
        kind = "fl" if self.controller == "tuned-fl" else "bounded"
        return tuned_controller(setting_for_scenario(scenario), kind)

    def offline_kwargs(self) -> dict:
        """Keyword arguments of :func:`~needle_gym.studies.rollout.filter_offline` beyond filter and options."""
        return {"estimate_curvature": True} if self.estimate_curvature else {}

    def rollout_kwargs(self) -> dict:
        """Keyword arguments of :func:`~needle_gym.studies.rollout.rollout` for this row (no controller)."""
        kw: dict = {"filter": self.filter}
        if self.filter_options:
            kw["filter_options"] = self.options
        if self.estimate_curvature:
            kw["estimate_curvature"] = True
        if self.curvature_feedback:
            kw["curvature_feedback"] = True
        return kw

    def settings(self) -> dict:
        """The row as the key of its cells; the recommended kind adds its controller (the gains of the record)."""
        d = asdict(self)
        if self.controller == "recommended":
            d["design"] = repr(self.make_controller())
        return d



def stack_row(u_max: float | None = None) -> Row:
    """The recommended stack (:func:`needle_gym.recommended`) as a :class:`Row` named :data:`STACK_ROW`: its filter
    and filter options, the curvature state, its controller fed ``k_hat``."""
    from needle_gym.controllers import DEFAULT_U_MAX
    from needle_gym.stack import recommended

    kw = recommended(DEFAULT_U_MAX if u_max is None else u_max)[0]
    return Row(STACK_ROW, kw["filter"], filter_options=kw["filter_options"], estimate_curvature=True,
               controller="recommended", curvature_feedback=True)
