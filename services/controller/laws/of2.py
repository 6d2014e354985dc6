"""OF² as a plug-in: :class:`services.controller.of2_equations.OF2Law` behind the controller contract.

The numbers are the law's own: :meth:`OF2Controller.step` is one :meth:`OF2Law.step` on the
measured positions and q_d, nothing added. Reads joint positions only.
"""

from __future__ import annotations

import numpy as np

from of2.controllers import ControllerContext, ControllerError, Param
from of2.robot import PAPER_K1, PAPER_K2, PAPER_KD
from of2.wire import TORQUE_MODE

from ..of2_equations import OF2Gains, OF2Law


class OF2Controller:
    """The paper's OF² law (Eqs. 2–15) in torque mode, the paper's gains by default."""

    SUMMARY = "OF², the paper's observer-free output feedback (Eqs. 2-15); the paper's gains"
    READS_VELOCITY = False
    NEEDS_MODEL = False
    COMMANDS = "torque"
    READS = "joint positions only"
    PARAMS = (
        Param("k2", PAPER_K2, "", "filter / feedback gain k2 of Eqs. (4), (5), (13), > 0"),
        Param("kd", PAPER_KD, "N·m/rad", "disturbance-estimate gain K_d of Eq. (15), > 0"),
        Param("k1", tuple(PAPER_K1.tolist()), "N·m", "diagonal of K1, the signum gain of Eq. (13), each > 0",
              per_joint=True),
    )
    mode = TORQUE_MODE

    @classmethod
    def check_params(cls, params: dict) -> None:
        """OF2Gains' own rules (every gain > 0)."""
        try:
            OF2Gains.from_dict(params)
        except ValueError as exc:
            raise ControllerError(f"controller 'of2': {exc}") from None

    def __init__(self, params: dict, context: ControllerContext) -> None:
        self.gains = OF2Gains.from_dict(params)
        self.law = OF2Law(self.gains, dt=context.dt)
        self._law_step = self.law.step

    def reset(self, q0: np.ndarray, q_d0: np.ndarray) -> None:
        """The law takes e(0) at its first step, which follows at the same instant."""
        self.law.reset()

    def step(self, t: float, q: np.ndarray, ref) -> np.ndarray:
        return self._law_step(q, ref.q)

    def telemetry(self) -> dict[str, list[float]]:
        tel = self.law.telemetry()
        return {"e": tel.e.tolist(), "e_f": tel.e_f.tolist(), "r_f": tel.r_f.tolist(), "p": tel.p.tolist(),
                "tau_d_hat": tel.tau_d_hat.tolist(), "sgn": tel.sgn.tolist()}
