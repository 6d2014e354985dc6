"""Every model parameter of the twin that is not a published fact: nominal, range, reason.

The twin's verdicts (which controller wins a cell of Table I) hang on numbers that Rethink
Robotics never published. This table is the one place that says which, what we use, how far
the truth may plausibly lie from it, and why. The defaults of :class:`SeaParams`,
:class:`~services.sim.firmware.FirmwareOptions`, :class:`~services.sim.effects.EffectParams`
and the interface profiles are checked against the nominal values here by the test suite
(tests/test_priors.py), and the table is rendered into docs/design.md and into the
report by :func:`markdown_table`.

Literature search (the project's search tool over public pages, code and docs;
docs/design.md says when): Rethink's SDK wiki documents the state/command path timing (100 Hz default,
"reliably" up to 800 Hz; ≈1.6 ms over ROS plus three 1 ms cycles inside the robot),
the speed ratio, the 0.2 s command timeout and the S1 gravity-assist springs; the URDF
gives masses, limits and a uniform 0.7 N·m·s/rad damping placeholder. No source found gives Baxter's SEA spring stiffness,
motor or gearbox inertia, torque-loop gains, friction, hysteresis, firmware PID gains,
encoder noise or the velocity filter of the joint boards. Those ranges are wide on
purpose. A per-joint value is a 7-tuple in the joint order [s0, s1, e0, e1, w0, w1, w2].

Units: rad, rad/s, N·m, N·m/rad, N·m·s/rad, kg·m², s, Hz.
"""

from __future__ import annotations

from dataclasses import dataclass

from of2 import vocab
from of2.robot import DAMPING, JOINTS, N_JOINTS

# Who says so: "published" = a number in Rethink's documentation or the URDF;
# "documented-approx" = the documentation gives an approximate figure;
# "unpublished" = nothing found, our estimate.
STATUSES = ("published", "documented-approx", "unpublished")


def _per_joint(big: float, wrist: float) -> tuple[float, ...]:
    return (big,) * 4 + (wrist,) * 3


@dataclass(frozen=True)
class Prior:
    """One model parameter with its uncertainty.

    Attributes:
        name: dotted name of the setting in the code (e.g. ``sea.spring_stiffness``).
        unit: SI unit text.
        nominal: the value the twin uses by default: a float, or a 7-tuple per joint.
        low, high: plausible range, same shape as ``nominal``.
        status: one of :data:`STATUSES`.
        reason: source or reasoning, in words.
    """

    name: str
    unit: str
    nominal: float | tuple[float, ...]
    low: float | tuple[float, ...]
    high: float | tuple[float, ...]
    status: str
    reason: str

    def __post_init__(self) -> None:
        if self.status not in STATUSES:
            raise ValueError(f"Prior {self.name}: status must be one of {STATUSES}, not {self.status!r}")
        shapes = {type(v) for v in (self.nominal, self.low, self.high)}
        if len(shapes) != 1:
            raise ValueError(f"Prior {self.name}: nominal, low and high must have the same shape")
        nom, lo, hi = (_as_tuple(v) for v in (self.nominal, self.low, self.high))
        if len(nom) not in (1, N_JOINTS) or not (len(nom) == len(lo) == len(hi)):
            raise ValueError(f"Prior {self.name}: one value or {N_JOINTS}")
        if any(not (a <= n <= b) for n, a, b in zip(nom, lo, hi)):
            raise ValueError(f"Prior {self.name}: nominal {nom} must lie in [{lo}, {hi}]")


def _as_tuple(v: float | tuple[float, ...]) -> tuple[float, ...]:
    return tuple(float(x) for x in v) if isinstance(v, tuple) else (float(v),)


URDF_DAMPING = tuple(float(b) for b in DAMPING)  # baxter.urdf's joint damping (0.7 on every joint)

# The wrist springs' plausible range reaches this factor above their nominal (of2/vocab.py
# WRIST_STIFFNESS, the `--wrist-stiffness` default); the sensitivity study moves them by it
# both ways (of2tools/studies/sensitivity.py).
WRIST_RANGE_FACTOR = 3.0

# A nominal value that is also a trial option's default is that option's term's default
# (of2/vocab.py), so the two cannot drift apart.
PRIORS: tuple[Prior, ...] = (
    # --- series-elastic actuators (services/sim/actuator.py SeaParams) -------------------
    Prior("sea.spring_stiffness", "N·m/rad", _per_joint(843.0, vocab.WRIST_STIFFNESS.default),
          _per_joint(400.0, 80.0), _per_joint(1500.0, WRIST_RANGE_FACTOR * vocab.WRIST_STIFFNESS.default), "unpublished",
          "843 is the figure commonly repeated for Baxter's large torsion springs, 250 for the wrists a "
          "recollection; no Rethink source found for either. Wrist range a factor 3 each way: OF²'s "
          "wrist limit cycle depends on it (see the wrist-stiffness sweep)."),
    Prior("sea.spring_damping", "N·m·s/rad", _per_joint(1.0, 0.1), _per_joint(0.0, 0.0), _per_joint(10.0, 1.0),
          "unpublished", "internal damping of a steel torsion spring: small; chosen, not measured."),
    Prior("sea.motor_inertia", "kg·m²", _per_joint(0.1, 0.02), _per_joint(0.03, 0.005), _per_joint(0.3, 0.06),
          "unpublished", "rotor inertia × gear ratio², order of magnitude of comparable 7-DOF arms' "
          "armature (MuJoCo Menagerie ≈0.1 on large joints); Baxter's motors and ratios unpublished."),
    Prior("sea.motor_damping", "N·m·s/rad", _per_joint(0.5, 0.1), _per_joint(0.0, 0.0), _per_joint(5.0, 1.0),
          "unpublished", "viscous loss of motor and gearbox, reflected; chosen."),
    Prior("sea.motor_friction", "N·m", _per_joint(0.3, 0.05), _per_joint(0.0, 0.0), _per_joint(2.0, 0.5),
          "unpublished", "Coulomb friction of motor and gearbox inside the torque loop (rejected by "
          "1/(1+K_p)); chosen."),
    Prior("sea.torque_kp", "1", _per_joint(8.0, 8.0), _per_joint(1.0, 1.0), _per_joint(20.0, 20.0),
          "unpublished", "gain of the torque loop on the spring deflection; Rethink's loop is unpublished; "
          "8 puts the locked-link loop at ω·h ≈ 0.3 at 1 kHz (our design)."),
    Prior("sea.torque_kd", "N·m·s/rad", _per_joint(53.6, 13.2), _per_joint(10.0, 2.0), _per_joint(150.0, 40.0),
          "unpublished", "torque-loop damping for a locked-link damping ratio 1.0 with the nominal "
          "inertia and stiffness (our design)."),
    Prior("sea.hysteresis", "N·m", _per_joint(0.0, 0.0), _per_joint(0.0, 0.0), _per_joint(2.0, 0.5),
          "unpublished", "half-width of the spring's torque–deflection hysteresis loop (Dahl model). "
          "Baxter's SEAJointState carries a 'hysteresis model' effort, so the real springs have some; "
          "its size is unpublished. Off by default (today's numbers)."),
    Prior("sea.hysteresis_stiffness", "N·m/rad", _per_joint(4000.0, 1000.0), _per_joint(1000.0, 250.0),
          _per_joint(20000.0, 5000.0), "unpublished",
          "initial slope of the Dahl hysteresis branch (how fast the loop's torque builds after a "
          "reversal); a few times the spring rate; chosen."),
    # --- joint-side damping and friction (services/sim/effects.py) ------------------------------------
    Prior("effects.link_damping", "N·m·s/rad", URDF_DAMPING, URDF_DAMPING, _per_joint(10.0, 5.0), "unpublished",
          "link-side viscous damping of each joint (MuJoCo joint damping). baxter.urdf gives 0.7 with "
          "friction 0.0 on every one of its 17 <dynamics> tags, the head pan and the two fixed hand joints "
          "included: a uniform placeholder, not a measurement. Nobody publishes a measured Baxter "
          "damping. Public hints at its order: Rethink's joint_torque_springs.py example caps its "
          "(controller) damping gains at 10 / 7.5 / 7.5 / 5 / 1.5 / 1.5 / 1.0 (cfg/JointSpringsExample.cfg), "
          "the rpiRobotics Baxter dynamic model uses 7 / 7 / 5 / 5 / 3 / 3 / 3 and calls them toy numbers. "
          "Range: the URDF's 0.7 up to 10 (big joints) and 5 (wrists: above both sources' wrist figures). "
          "The default stays 0.7 (no documented fact says otherwise); the PID rows of Table I cannot "
          "constrain it, OF²'s prediction hangs on it (the third calibration plan)."),
    Prior("effects.coulomb", "N·m", _per_joint(0.0, 0.0), _per_joint(0.0, 0.0), _per_joint(5.0, 2.0),
          "unpublished", "link-side dry friction of bearings and cable pass-throughs (MuJoCo frictionloss); "
          "unpublished (the URDF's friction 0.0 is the same placeholder as its damping); 0–5 N·m on the "
          "big joints (≤ 10 % of their 50 N·m effort limits, s1 5 %), 0–2 N·m on the wrists (≈13 % of "
          "15 N·m); off by default (the URDF's 0)."),
    Prior("effects.stiction", "N·m", _per_joint(0.0, 0.0), _per_joint(0.0, 0.0), _per_joint(7.5, 3.0),
          "unpublished", "breakaway friction at rest (≥ Coulomb, Stribeck drop to Coulomb over "
          "effects.stribeck_velocity); up to 1.5 × the Coulomb range; off by default."),
    Prior("effects.stribeck_velocity", "rad/s", 0.02, 0.005, 0.1, "unpublished",
          "speed over which stiction falls to Coulomb friction; a typical order for geared joints."),
    # --- S1 gravity-assist spring (services/sim/effects.py) -----------------------------
    Prior("effects.s1_spring_share", "1", vocab.S1_SPRING_SHARE.default, 0.0, 1.0, "unpublished",
          "fraction of s1's gravity torque at the paper's start pose that Baxter's S1 springs carry. "
          "Rethink documents the springs and an internal spring model beside the KDL gravity model, not "
          "their size; 0.5 is the issue's 'roughly half', a hypothesis to test. Used only when "
          "s1_spring is on (off by default)."),
    Prior("effects.s1_spring_model_error", "1", vocab.S1_SPRING_MODEL_ERROR.default, -0.2, 0.2, "unpublished",
          "relative error of the robot's own spring model (what its gravity compensation subtracts); "
          "0 = exact."),
    # --- motor torque–speed limit (services/sim/effects.py) ------------------------------
    Prior("effects.no_load_speed_ratio", "1", 1.5, 1.0, 2.0, "unpublished",
          "the drive's no-load speed as a multiple of the URDF velocity limit (1.5 rad/s big joints, "
          "4 rad/s wrists): the available torque falls linearly from the effort limit at rest to zero "
          "there. A velocity limit is usually set below the motor's no-load speed, so ≥ 1; Baxter's "
          "motors, gear ratios and torque-loop bandwidth are unpublished, so up to 2 (1.5 is the middle, "
          "not a measurement). Used only when effects.torque_speed_limit is on (off by default)."),
    # --- firmware (services/sim/firmware.py) -------------------------------------------------
    Prior("firmware.pid_gains", "N·m/rad, N·m/(rad·s), N·m·s/rad", 1.0, 0.1, 30.0, "unpublished",
          "Baxter's firmware PID gains are unpublished; the twin uses baxter_simulator's public gains, "
          "openly retuned for stability in our model (docs/design.md). Range as a factor on P and D: "
          "the public P gains are up to 30× the retuned ones."),
    Prior("firmware.velocity_filter_hz", "Hz", vocab.VELOCITY_FILTER.default, 10.0, 300.0, "unpublished",
          "cut-off of the first-order low-pass on the differentiated encoder position that feeds the "
          "PID's derivative when pid_velocity='encoder'; the joint boards' estimator is unpublished."),
    Prior("encoder.resolution", "rad", 2 * 3.141592653589793 / 2**14, 2 * 3.141592653589793 / 2**17,
          2 * 3.141592653589793 / 2**12, "unpublished",
          "14-bit absolute encoders assumed (DESIGN.md); 12 to 17 bits plausible."),
    Prior("encoder.noise_std", "rad", vocab.ENCODER_NOISE.default, 0.0, 1e-3, "unpublished",
          "reported-position noise; off by default."),
    # --- interface (services/sim/interface.py) -------------------------------------------
    Prior("interface.state_rate_hz", "Hz", vocab.STATE_RATE.default, 100.0, 1000.0, "published",
          "Rethink SDK wiki (Arm Control Overview): SDK publishers and subscribers run at 100 Hz by "
          "default and reliably up to 800 Hz; the paper says its loop ran at 1 kHz."),
    Prior("interface.latency_s", "s", 0.0046, 0.003, 0.008, "documented-approx",
          "Rethink SDK wiki: ≈1.6 ms for the command over ROS, then ≈1 ms each for the joint-control "
          "listener, the motor controller and the joint board (\"approximately\")."),
    Prior("interface.jitter_s", "s", 0.001, 0.0, 0.003, "unpublished",
          "spread of the command's arrival: the listener is polled asynchronously once per 1 ms (uniform "
          "0–1 ms, documented loop period), plus unpublished ROS/network jitter (range)."),
)

BY_NAME = {p.name: p for p in PRIORS}


def prior(name: str) -> Prior:
    """The prior called ``name`` (KeyError names the known ones)."""
    try:
        return BY_NAME[name]
    except KeyError:
        raise KeyError(f"no prior {name!r}; known: {', '.join(BY_NAME)}") from None


def _fmt_value(v: float | tuple[float, ...]) -> str:
    vals = _as_tuple(v)
    if len(vals) == 1:
        return f"{vals[0]:.4g}"
    if len(set(vals)) == 1:
        return f"{vals[0]:.4g}"
    if len(set(vals[:4])) == 1 and len(set(vals[4:])) == 1:
        return f"s0–e1 {vals[0]:.4g}; w0–w2 {vals[4]:.4g}"
    return " / ".join(f"{j} {x:.4g}" for j, x in zip(JOINTS, vals))


def markdown_table() -> str:
    """The priors as a Markdown table (name, nominal, range, unit, status, reason)."""
    rows = ["| parameter | nominal | plausible range | unit | status | reason / source |",
            "|---|---|---|---|---|---|"]
    for p in PRIORS:
        rng = f"{_fmt_value(p.low)} … {_fmt_value(p.high)}"
        rows.append(f"| `{p.name}` | {_fmt_value(p.nominal)} | {rng} | {p.unit} | {p.status} | {p.reason} |")
    return "\n".join(rows) + "\n"


if __name__ == "__main__":  # python -m services.sim.priors: the table for docs/design.md
    print(markdown_table(), end="")
