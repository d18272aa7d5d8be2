"""Per-link statistics of a fleet run, and the ``[comms]`` section they amount to.

A link is one key heard by one node: j → i for the observer messages (the digraph's edges,
j = 0 the leader, sent by the plant process), plant → i for agent i's measurements, i →
plant for its thrust. For each: packets sent (by the sender, on the key), received (by the
receiver), loss = 1 − received / sent, and the one-way latency of every packet received
(the receive minus the send time on the machine's monotonic clock): p50, p99, max.

:func:`comms_section` writes the agent-to-agent links as ``[[comms.overrides]]`` of the
link model (docs/comms.md): a delay ``delay + U[0, jitter]`` matched to the measured p50 and
p99 (the uniform law whose median and 99th percentile they are; the fixed part clipped at
0) and the measured loss as ``loss_p``, with ``periods = h``. The leader's links are left
out: the link model keeps the virtual leader continuous (``comms.leader_period = 0``).
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["latency_summary", "link_table", "uniform_fit", "comms_section"]


def latency_summary(values_ns) -> dict:
    """``{"n", "p50", "p99", "max"}`` in ms of one-way latencies given in ns (None when empty)."""
    v = np.asarray(values_ns, float) / 1e6
    if v.size == 0:
        return {"n": 0, "p50": None, "p99": None, "max": None}
    p50, p99 = np.percentile(v, [50, 99])
    return {"n": int(v.size), "p50": float(p50), "p99": float(p99), "max": float(v.max())}


def _row(kind: str, sender: str, receiver: str, key: str, results: dict) -> dict:
    sent = int(results[sender]["sent"].get(key, 0))
    got = int(results[receiver]["received"].get(key, 0))
    return {"kind": kind, "sender": sender, "receiver": receiver, "sent": sent, "received": got,
            "loss": (sent - got) / sent if sent else None,
            "latency_ms": results[receiver]["latency_ms"].get(key, latency_summary([]))}


def link_table(scenario, results: dict, keys) -> list[dict]:
    """Every link of the run, messages first.

    Parameters
    ----------
    scenario : Scenario
    results : dict
        Node name (``"plant"``, ``"agent_<i>"``) -> the node's result (``sent``,
        ``received`` and ``latency_ms`` (:func:`latency_summary`) by key).
    keys : Keys
    """
    from .reference import slot_nodes

    rows = []
    for a in scenario.agents:
        me = f"agent_{a.id}"
        for j in (j for j in slot_nodes(scenario, a.id) if j >= 0):
            r = _row("msg", "plant" if j == 0 else f"agent_{j}", me, keys.msg(j), results)
            r["link"] = f"{j}->{a.id}"
            rows.append(r)
    for a in scenario.agents:
        me = f"agent_{a.id}"
        rows.append({**_row("sense", "plant", me, keys.sense(a.id), results), "link": f"plant->{a.id}"})
        rows.append({**_row("act", me, "plant", keys.act(a.id), results), "link": f"{a.id}->plant"})
    return rows


def uniform_fit(p50: float, p99: float) -> tuple[float, float]:
    """(delay, jitter) of the uniform law U[delay, delay + jitter] with median p50 and 99th
    percentile p99 (seconds); the delay clipped at 0 (then the jitter keeps p99)."""
    jitter = max(0.0, (p99 - p50) / 0.49)
    delay = p50 - jitter / 2
    if delay < 0:
        delay, jitter = 0.0, max(p99 / 0.99, 0.0)
    return delay, jitter


def comms_section(rows: list[dict], h: float, header: str) -> str:
    """The ``[comms]`` TOML of the measured agent-to-agent links (see the module docstring)."""
    links = [r for r in rows if r["kind"] == "msg" and r["sender"] != "plant"
             and r["latency_ms"]["n"] > 0]
    fits = []
    for r in links:
        d, j = uniform_fit(r["latency_ms"]["p50"] / 1e3, r["latency_ms"]["p99"] / 1e3)
        fits.append((r, d, j))
    lines = [f"# {line}" for line in header.splitlines()]
    lines += ["# one-way latency fitted per link as delay + U[0, jitter] (median and 99th percentile",
              "# kept), loss_p the measured loss; the leader's links stay ideal (continuous)",
              "[comms]", f"periods = {h!r}"]
    if fits:
        lines.append(f"delay = {float(np.median([d for _, d, _ in fits])):.6g}")
        lines.append(f"jitter = {float(np.median([j for _, _, j in fits])):.6g}")
    for r, d, j in fits:
        s, rcv = r["link"].split("->")
        lines += ["", "[[comms.overrides]]", f"sender = {int(s)}", f"receiver = {int(rcv)}",
                  f"delay = {d:.6g}", f"jitter = {j:.6g}",
                  f"loss_p = {r['loss'] if r['loss'] is not None and math.isfinite(r['loss']) else 0.0:.6g}"]
    return "\n".join(lines) + "\n"
