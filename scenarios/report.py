"""Text tables of run results."""
from __future__ import annotations


def score_table(result: dict) -> str:
    """The nuPlan-style score of one run with its parts, as a fixed-width table."""
    m = result["metrics"]
    rows = [("score (x100)", f"{100.0 * m['score']:.2f}")]
    rows += [(f"  x {k}", f"{v:.2f}") for k, v in m["multipliers"].items()]
    rows += [(f"  + {k}", f"{v:.3f}") for k, v in m["weighted"].items()]
    rows += [("  ego progress", f"{m['ego_progress_m']:.1f} m"), ("  expert progress", f"{m['expert_progress_m']:.1f} m"),
             ("  min TTC", "inf" if m["min_ttc"] is None or m["min_ttc"] == float("inf") else f"{m['min_ttc']:.2f} s"),
             ("  collisions (at fault)", f"{len(m['collisions'])} ({len(m['at_fault_collisions'])})")]
    rows += [("end", result["end_reason"]), ("simulated", f"{result['duration_s']:.1f} s"),
             ("vehicles seen", str(result["num_vehicles"])), ("planner faults", str(result["planner_faults"])),
             ("wall time", f"{result['wall_time_s']:.1f} s")]
    width = max(len(k) for k, _ in rows)
    title = f"{result['config']['planner']} on {result['config']['scenario']['network']}"
    lines = [title, "-" * max(len(title), width + 12)]
    lines += [f"{k:<{width}}  {v:>10}" for k, v in rows]
    return "\n".join(lines)
