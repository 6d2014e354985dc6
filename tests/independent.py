"""Eq. (33) and Eq. (34) recomputed from a recording's raw MCAP JSON by code that shares
nothing with the project's reader (``of2.analysis``) or metrics (``of2.metrics``):
the mcap library for the records, ``json`` for the messages, numpy for the sums.

Written from the paper's definitions, not from the project's code:

* Eq. (33): Σ over the 7 joints of sqrt(Σ over samples of (q_d − q)²), rad, over the
  samples that a Reference answered (matched to the JointState by ``seq``).
* Eq. (34): Σ over the 7 joints of |mean over the same samples of τ|, N·m, with τ the
  JointState's ``commanded_effort`` (controller torque) or ``effort`` (total).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from mcap.reader import make_reader


def raw_streams(path: Path) -> tuple[dict[int, dict], dict[int, list[float]]]:
    """(JointState by seq, Reference q_d by seq) straight from the file."""
    states: dict[int, dict] = {}
    refs: dict[int, list[float]] = {}
    with open(path, "rb") as f:
        for _schema, channel, message in make_reader(f).iter_messages():
            if channel.topic.endswith("/baxter/right/joint_states"):
                m = json.loads(message.data)
                states[m["seq"]] = m
            elif channel.topic.endswith("/baxter/right/reference"):
                m = json.loads(message.data)
                refs[m["seq"]] = m["q_d"]
    return states, refs


def eq33_eq34(path: Path) -> dict[str, float]:
    """{"samples", "error_norm", "torque_controller", "torque_total"} from the raw file."""
    states, refs = raw_streams(path)
    seqs = sorted(set(states) & set(refs))
    q = np.array([states[k]["position"] for k in seqs])
    q_d = np.array([refs[k] for k in seqs])
    e = q_d - q
    tau_c = np.array([states[k]["commanded_effort"] for k in seqs])
    tau = np.array([states[k]["effort"] for k in seqs])
    return {"samples": len(seqs),
            "error_norm": float(sum(np.sqrt((e[:, j] ** 2).sum()) for j in range(e.shape[1]))),
            "torque_controller": float(sum(abs(tau_c[:, j].mean()) for j in range(7))),
            "torque_total": float(sum(abs(tau[:, j].mean()) for j in range(7)))}


def raw_messages(path: Path, suffix: str) -> list[dict]:
    """Every message of the channel ``<namespace>/<suffix>``, JSON-decoded, in file order."""
    with open(path, "rb") as f:
        return [json.loads(m.data) for _s, ch, m in make_reader(f).iter_messages(log_time_order=False)
                if ch.topic.endswith("/" + suffix)]


def held_impulse(t: np.ndarray, f: np.ndarray) -> float:
    """Σ f[k]·(t[k+1] − t[k]), the last sample held for one median step (N·s)."""
    dt = np.diff(t)
    return float((f[:-1] * dt).sum() + f[-1] * np.median(dt))
