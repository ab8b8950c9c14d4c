"""The PLC's force during the felt's pressings, paired with the depth it was felt at (for the service tests).

In the PLC's time (`ts`: the scan that sampled them; OPC UA delivers a subscription's changes item by item,
not in the order they happened): the depth a force was felt at is the last one the PLC sampled up to that
scan. A pressing: the scans from the depth's rise over 0.5 mm to its fall under it. Its first and last
depth are the shoe entering and leaving the felt along the contact's normal (the approach and the retract
at 50 mm/s): the force there passes through every value up to the plan's, as it must; the path is what lies
between. (A force of 0 is the drive between two passes.)
"""

from __future__ import annotations


def pressings(samples: list[tuple[float, str, float]]) -> tuple[list[list[float]], list[tuple[float, float]],
                                                                 list[tuple[float, float]]]:
    """From (ts, signal, value) of `<tool>.force_n` and `<tool>.pressing_depth_mm`: the pressings (their depths),
    the (force, depth) pairs inside a pressing (not at its first or last depth), and each pressing's deepest
    (force, depth) pair (the path's depth: the ramps rise to it and fall from it; a path's depth barely changes
    and the PLC publishes a change only, so a pressing may hold no sample but its ends)."""
    mine = sorted((ts, not k.endswith("pressing_depth_mm"), k, v) for ts, k, v in samples)
    runs: list[list[float]] = []
    felt: list[tuple[float, int, int]] = []  # (force, pressing, index of its depth in the pressing)
    depth = 0.0
    for _, _, k, v in mine:
        if k.endswith("pressing_depth_mm"):
            if v > 0.5 and depth <= 0.5:
                runs.append([])
            if v > 0.5:
                runs[-1].append(v)
            depth = v
        elif depth > 0.5 and v > 0.0:
            felt.append((v, len(runs) - 1, len(runs[-1]) - 1))
    inside = [(f, runs[r][i]) for f, r, i in felt if 0 < i < len(runs[r]) - 1]
    deepest = [max((f, runs[r][i]) for f, r, i in felt if r == n) for n in sorted({r for _, r, _ in felt})]
    return runs, inside, deepest
