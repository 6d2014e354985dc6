"""The emulated firmware's realism switches (:class:`FirmwareOptions`), apart from the
firmware's compiled arithmetic (services/sim/firmware.py) so that the tools can read the
switches' terms (TrialSpec, the CLI) without compiling the sim's kernels.

Each field is declared by its term in of2/vocab.py through :func:`of2.vocab.switch`: that
one line is the switch's whole declaration (docs/architecture.md, "Adding a sim switch").
"""

from __future__ import annotations

from dataclasses import dataclass

from of2 import vocab


@dataclass(frozen=True)
class FirmwareOptions:
    """Realism switches of the emulated firmware; the defaults are the nominal twin's.

    Attributes:
        pid_velocity: ``"true"`` (the PID's derivative on the simulator's link velocity) or
            ``"encoder"`` (on a low-passed finite difference of the measured positions).
        velocity_filter_hz: cut-off of that low-pass (Hz, first order), a prior.
        velocity_limits: ``"urdf"`` (e1 1.5 rad/s) or ``"paper"`` (e1 2 rad/s).
        limiter_feedforward: position mode feeds the limiter's setpoint rate to the
            derivative (ṡ − q̇); False = derivative on the measurement only (−q̇).
        gravity_payload: the robot's gravity model includes the payload mass.
    """

    pid_velocity: str = vocab.switch(vocab.PID_VELOCITY)
    velocity_filter_hz: float = vocab.switch(vocab.VELOCITY_FILTER)
    velocity_limits: str = vocab.switch(vocab.VELOCITY_LIMITS)
    limiter_feedforward: bool = vocab.switch(vocab.LIMITER_FEEDFORWARD)
    gravity_payload: bool = vocab.switch(vocab.GRAVITY_PAYLOAD)

    def __post_init__(self) -> None:
        vocab.check_fields(self)  # each field's range or choices, declared once in of2/vocab.py
