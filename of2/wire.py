"""Every wire constant in one place: key expressions, modes, encodings.

Keys are written here *after* the namespace prefix (default ``of2``); use
:func:`key` to build the full key expression for a namespace.
"""

from __future__ import annotations

DEFAULT_NAMESPACE = "of2"

# The version of this contract. 2: the controller sends its telemetry and reference for
# consecutive steps in one ControllerOutput on CONTROLLER_OUTPUT instead of a Reference and a
# ControllerTelemetry each step (docs/design.md, "Wire versions"). Services state it in their
# ``status`` reply (``wire``) and the recorder in each recording's summary metadata.
VERSION = 2

# --- key expressions (after the namespace prefix) -------------------------
JOINT_STATES = "baxter/right/joint_states"
JOINT_COMMAND = "baxter/right/joint_command"
REFERENCE = "baxter/right/reference"
TELEMETRY = "controller/right/telemetry"
EVENTS = "events"
CONTACTS = "baxter/right/contacts"  # sim → all, each step of a trial whose scenario asks for it
# Baxter bridge → all: the robot's own SEAJointState efforts (gravity, hysteresis, crosstalk models).
ROBOT_EFFORTS = "baxter/right/robot_efforts"
# controller → recorder and live views: ControllerOutput, the telemetry and reference of up to
# OUTPUT_BATCH steps; recordings hold them as TELEMETRY and REFERENCE messages, one per step.
CONTROLLER_OUTPUT = "controller/right/output"
OUTPUT_BATCH = 20  # samples a ControllerOutput carries at most as sent (the schema allows 50)
OUTPUT_WINDOW_S = 0.02  # ... or the simulated span after which the controller sends what it has
SIM_CONTROL = "sim/control"
CONTROLLER_CONTROL = "controller/control"
RECORDER_CONTROL = "recorder/control"
ALIVE = "alive"  # liveliness tokens live at ``<ns>/alive/<service>``

SERVICES = ("sim", "controller", "recorder")
CONTROL_KEYS = {
    "sim": SIM_CONTROL,
    "controller": CONTROLLER_CONTROL,
    "recorder": RECORDER_CONTROL,
}

# The recorded streams: each is one MCAP channel, one message per sample. Every one may be
# published as it is; the controller sends TELEMETRY and REFERENCE inside CONTROLLER_OUTPUT.
STREAM_KEYS = (JOINT_STATES, JOINT_COMMAND, REFERENCE, TELEMETRY, EVENTS, CONTACTS, ROBOT_EFFORTS)

# Message type carried on each stream key: the schema file is schemas/<type>.json.
MESSAGE_TYPE = {
    JOINT_STATES: "JointState",
    JOINT_COMMAND: "JointCommand",
    REFERENCE: "Reference",
    TELEMETRY: "ControllerTelemetry",
    EVENTS: "Event",
    CONTACTS: "ContactState",
    ROBOT_EFFORTS: "RobotEfforts",
}
# Bus keys that carry batches of recorded streams (not recorded as such: split on arrival).
BATCH_TYPE = {CONTROLLER_OUTPUT: "ControllerOutput"}
BATCH_SPLITS_INTO = {CONTROLLER_OUTPUT: (TELEMETRY, REFERENCE)}
CONTROL_REQUEST = "ControlRequest"
CONTROL_REPLY = "ControlReply"
ALL_MESSAGE_TYPES = tuple(MESSAGE_TYPE.values()) + tuple(BATCH_TYPE.values()) + (CONTROL_REQUEST, CONTROL_REPLY)

# --- JointCommand modes, as baxter_core_msgs/JointCommand -----------------
POSITION_MODE = 1
VELOCITY_MODE = 2  # defined by Baxter; not accepted by this sim
TORQUE_MODE = 3
RAW_POSITION_MODE = 4
ACCEPTED_MODES = (POSITION_MODE, TORQUE_MODE, RAW_POSITION_MODE)
MODE_NAMES = {POSITION_MODE: "position", TORQUE_MODE: "torque", RAW_POSITION_MODE: "raw_position"}

# --- encodings -------------------------------------------------------------
MCAP_SCHEMA_ENCODING = "jsonschema"
MCAP_MESSAGE_ENCODING = "json"  # Foxglove/Lichtblick decode JSON, not msgpack
MAX_PAYLOAD_BYTES = 64 * 1024  # anything larger is rejected before decoding
# ControlRequest / ControlReply only: a replayed demonstration (a sampled trajectory)
# travels in the controller's configure request and the recorder's metadata.
MAX_CONTROL_PAYLOAD_BYTES = 4 * 1024 * 1024

# --- control operations ----------------------------------------------------
CONTROL_OPS = ("status", "reset", "configure", "start", "stop", "open", "close", "estop")
# ``status {"probe": TOKEN}``: the service publishes an ``events`` entry with this code and
# ``data.probe`` = TOKEN; the recorder lists the probes it received since its ``open`` in its
# status (``probes``: source → tokens), so an orchestrator can check that a publisher's
# messages reach the recorder before a trial starts (of2tools/run/trial.py).
ROUTE_PROBE = "route_probe"
MAX_PROBE_CHARS = 64


def key(namespace: str, suffix: str) -> str:
    """Full key expression for ``suffix`` under ``namespace`` (e.g. ``of2/events``)."""
    return f"{namespace.rstrip('/')}/{suffix}"


def alive_key(namespace: str, service: str) -> str:
    """Liveliness token key of one service."""
    return key(namespace, f"{ALIVE}/{service}")
