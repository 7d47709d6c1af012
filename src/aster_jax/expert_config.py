"""``ExpertConfig``, the settings of ``expert.train_expert``, in a module without jax, so that
``aster-jax --help`` and the CLI's argument parser do not import the numerical stack."""

import dataclasses


@dataclasses.dataclass(frozen=True)
class ExpertConfig:
    """Settings of ``train_expert`` (chosen here; none is in the paper)."""

    iterations: int = 2000  # Adam steps
    batch: int = 128  # cases per step
    horizon_steps: int = 140  # control steps flown per case in training (1.4 s)
    hover_share: float = 0.25  # share of cases starting as an evaluation track (hover, inverted first gate)
    learning_rate: float = 3e-4
    max_grad_norm: float = 1.0
    noise: float = 0.05  # std of the Gaussian added to the pre-tanh mean in training
    w_vz: float = 0.5  # (s/m)^2, weight of the downward speed in gate_cost
    w_floor: float = 100.0  # 1/m^2, quadrotor below 0.35 m, payload below 0.25 m
    w_above: float = 10.0  # 1/m^2, payload above the rotor plane
    w_smooth: float = 0.1  # squared action change
    w_exit: float = 0.0  # the floor and above penalties of the first step out of the workspace, counted again for each step left
    w_next: float = 0.0  # weight of the soft minimum of gate_cost toward the NEXT waypoint over the steps after the pass (0: off)
    eval_cases: int = 512  # held-out cases of pass_rate (fixed key)
    eval_steps: int = 200  # control steps flown per case in pass_rate
    after_steps: int = 60  # steps both bodies must stay in the workspace after the pass
    eval_every: int = 200  # iterations between pass_rate reports and saves
    keep: str = "last"  # which policy policy/ holds: "last" (as the recorded E3) or "best" (highest held-out pass share)
    seed: int = 0

    def __post_init__(self):
        for name in ("iterations", "batch", "horizon_steps", "eval_cases", "eval_steps", "after_steps", "eval_every"):
            if int(getattr(self, name)) <= 0:
                raise ValueError(f"ExpertConfig.{name} must be positive, got {getattr(self, name)}")
        if not 0.0 <= self.hover_share <= 1.0:
            raise ValueError(f"ExpertConfig.hover_share must lie in [0, 1], got {self.hover_share}")
        if self.after_steps >= self.eval_steps:
            raise ValueError("ExpertConfig.after_steps must be shorter than eval_steps")
        if self.keep not in ("last", "best"):
            raise ValueError(f"ExpertConfig.keep must be 'last' or 'best', got {self.keep!r}")
