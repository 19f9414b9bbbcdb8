"""The RL domain's errors, in a module of their own so that every module of rl/ and the worker,
light (the CLI's) or heavy (torch, gymnasium), can raise them without importing the others."""

from __future__ import annotations

__all__ = ["Diverged", "InvalidConfig"]


class InvalidConfig(ValueError):
    """A study config, a trial's parameters or the env they name, that the worker cannot run.

    The worker completes such a trial as infeasible with "invalid config: <reason>"; the CLI
    prints the reason as a one-line error."""

    def __init__(self, reason: str) -> None:
        super().__init__(reason)
        self.reason = reason


class Diverged(ArithmeticError):
    """Training produced NaN/inf (losses, actions, observations, rewards or weights).

    The worker completes such a trial as infeasible, with `reason` as the infeasible reason.
    """

    def __init__(self, reason: str) -> None:
        super().__init__(reason)
        self.reason = reason
