"""Derive the Foxglove channels of a recording (or of the live view) from bus messages.

:class:`FoxgloveDeriver` sees every decoded bus message with its log time and
returns the Foxglove messages to write beside it:

* per joint state, at most ``rate_hz`` times per second of *simulated* time
  (default 50 Hz, so a 1 kHz trial costs 1/20 of a forward-kinematics call per
  step): ``viz/transforms`` (the seven jointed links relative to their parents)
  and ``viz/joint_states``;
* once per ``static_period_s`` of simulated time, and at the first state of a
  trial: ``viz/transforms_static`` (every welded frame: torso, helper links,
  hand, gripper, payload, table, object) and ``viz/scene`` (one frame-locked
  entity per body with its primitives), so a viewer that seeks finds them
  within a second;
* per event: ``viz/log``;
* with a pick object, per ContactState (``baxter/right/contacts``, when the trial
  publishes them) at the same rate: a ``viz/transforms`` entry world → ``pick_object``
  at the recorded ``object_position``. The object's orientation is not recorded, so it
  is drawn upright; once such a message arrives the object leaves the static frames.

Timestamps inside the Foxglove messages equal the MCAP log time of the bus
message they come from, so the 3D panel and the plots share one timeline.
"""

from __future__ import annotations

import logging
import math
import threading

from of2 import codec, wire

from . import foxglove as fx
from .kinematics import ArmKinematics, compile_model

log = logging.getLogger(__name__)

_ZERO_STAMP = '"timestamp":{"sec":0,"nsec":0}'
CONTACTS = getattr(wire, "CONTACTS", "baxter/right/contacts")
OBJECT_FRAME = "pick_object"


class FoxgloveDeriver:
    """Stateful: remembers which 3D frames it already emitted.

    Args:
        trial_metadata: the ``of2.trial`` metadata (kept for context; unused by the geometry).
        model_mjcf: the arm's MJCF text; without it only joint states and logs are derived.
        rate_hz: 3D and joint-state rate in simulated time (Hz, > 0).
        static_period_s: period of static transforms and scene in simulated time (s, > 0).
        kinematics: False to emit only joint states and logs (no MuJoCo).
    """

    def __init__(self, trial_metadata: dict | None = None, *, model_mjcf: str | None = None, rate_hz: float = 50.0,
                 static_period_s: float = 1.0, kinematics: bool = True):
        if not (isinstance(rate_hz, (int, float)) and math.isfinite(rate_hz) and rate_hz > 0):
            raise ValueError(f"rate_hz must be a positive number of Hz, not {rate_hz!r}")
        if not (isinstance(static_period_s, (int, float)) and math.isfinite(static_period_s) and static_period_s > 0):
            raise ValueError(f"static_period_s must be a positive number of seconds, not {static_period_s!r}")
        self.rate_hz = float(rate_hz)
        self.static_period_s = float(static_period_s)
        self._model_mjcf = model_mjcf
        self._kin = None
        self._kin_wanted = kinematics and model_mjcf is not None
        self._static_json = ""
        self._scene_json = ""
        self._object_live = False
        self._object_k = -1
        self._trial: str | None = None
        self._last_t = -math.inf
        self._frame_k = -1
        self._static_k = -1

    def warm_up(self) -> None:
        """Import MuJoCo and compile the model now (in a background thread), so the first
        joint state of the trial does not wait for it (~0.3 s on a 2-core machine)."""
        if not self._kin_wanted:
            return

        def work() -> None:
            try:

                compile_model(self._model_mjcf)
            except Exception:  # reported (once) when the first joint state needs it
                pass

        threading.Thread(target=work, name="viz-warm-up", daemon=True).start()

    def _kinematics(self):
        if self._kin is None and self._kin_wanted:
            try:

                self._kin = ArmKinematics(self._model_mjcf)
            except Exception as exc:  # no MuJoCo, or an MJCF it cannot compile: keep recording
                log.warning("no 3D channels: forward kinematics unavailable (%s)", exc)
                self._kin_wanted = False
                return None
            # The static transforms and the scene never change but for their timestamps:
            # encode them once, stamped 0, and put the time in by text substitution.
            st = self._kin.static_poses(exclude=(OBJECT_FRAME,) if self._object_live else ())
            self._static_json = fx.to_json(fx.frame_transforms(
                0, st.parents, st.children, st.position.tolist(), st.quat_wxyz.tolist())).decode()
            self._scene_json = fx.to_json(fx.scene_update(0, self._kin.primitives())).decode()
        return self._kin

    def derive(self, suffix: str, msg: dict, log_time_ns: int) -> list[tuple[str, bytes]]:
        """Foxglove messages ``[(viz suffix, JSON bytes)]`` for one validated bus message
        of stream ``suffix`` logged at ``log_time_ns`` (ns since the epoch)."""
        if suffix == wire.JOINT_STATES:
            return self._joint_state(msg, log_time_ns)
        if suffix == wire.EVENTS:
            return [(fx.VIZ_LOG, fx.to_json(fx.log(log_time_ns, msg)))]
        if suffix == CONTACTS and "object_position" in msg:
            return self._object(msg, log_time_ns)
        return []

    def _object(self, msg: dict, lt: int) -> list[tuple[str, bytes]]:
        kin = self._kinematics()
        if kin is None or not kin.has_frame(OBJECT_FRAME):
            return []
        if not self._object_live:
            self._object_live = True
            st = kin.static_poses(exclude=(OBJECT_FRAME,))
            self._static_json = fx.to_json(fx.frame_transforms(
                0, st.parents, st.children, st.position.tolist(), st.quat_wxyz.tolist())).decode()
        k = math.floor(float(msg["t"]) * self.rate_hz + 1e-9)
        if k <= self._object_k:
            return []
        self._object_k = k
        return [(fx.VIZ_TRANSFORMS, fx.frame_transforms_json(
            lt, (kin.parent_of[OBJECT_FRAME],), (OBJECT_FRAME,), (msg["object_position"],), ((1.0, 0.0, 0.0, 0.0),)))]

    def _joint_state(self, msg: dict, lt: int) -> list[tuple[str, bytes]]:
        t = float(msg["t"])
        trial = msg.get("trial_id")
        if trial != self._trial or t < self._last_t:  # a new trial (live view) starts its timeline again
            self._trial, self._frame_k, self._static_k, self._object_k = trial, -1, -1, -1
        self._last_t = t
        out: list[tuple[str, bytes]] = []
        k = math.floor(t * self.rate_hz + 1e-9)
        if k <= self._frame_k:
            return out
        self._frame_k = k
        names, q = msg["names"], msg["position"]
        kin = self._kinematics()
        if kin is not None:
            sk = math.floor(t / self.static_period_s + 1e-9)
            if sk > self._static_k:
                self._static_k = sk
                stamp = '"timestamp":{"sec":%d,"nsec":%d}' % divmod(lt, 1_000_000_000)
                out.append((fx.VIZ_TRANSFORMS_STATIC, self._static_json.replace(_ZERO_STAMP, stamp).encode()))
                out.append((fx.VIZ_SCENE, self._scene_json.replace(_ZERO_STAMP, stamp).encode()))
            kin.set_joints(names, q)
            mp = kin.moving_poses()
            out.append((fx.VIZ_TRANSFORMS, fx.frame_transforms_json(
                lt, mp.parents, mp.children, mp.position.tolist(), mp.quat_wxyz.tolist())))
        # The message was validated (every number finite): orjson writes the same JSON values
        # (shortest round-trip floats) as fx.to_json in a tenth of the time.
        out.append((fx.VIZ_JOINT_STATES, codec.to_json(fx.joint_states(
            lt, names, q, msg.get("velocity"), msg.get("effort")))))
        return out

    def quiet(self, msg: dict) -> bool:
        """True when the validated joint state ``msg`` gives no Foxglove message (its frame
        at ``rate_hz`` was already emitted): what :meth:`derive` would return for it is
        ``[]``, and this updates the same state. The recorder asks this first for each of
        its 1,000 joint states a second, of which ``derive`` is needed for 50."""
        t = msg["t"]
        if t < self._last_t or msg.get("trial_id") != self._trial or \
                math.floor(t * self.rate_hz + 1e-9) > self._frame_k:
            return False
        self._last_t = t
        return True
