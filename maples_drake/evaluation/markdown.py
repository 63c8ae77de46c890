"""The evaluation's report: ``report.md`` and the one-screen summary.

:func:`render_markdown` writes exactly the numbers of :func:`maples_drake.evaluation.numbers.collect`
into tables, in the display units of the row labels; :func:`summary` prints the main table.

Table layout: one row per metric, one column per controller; a cell is ``mean [low, high]``, with
``(n=…)`` where fewer episodes than the experiment's have a value (e.g. time to goal of the
successful ones). Values are rounded to three significant digits.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from maples_drake.assembly import controller_registry
from maples_drake.evaluation.experiments import EXPERIMENTS
from maples_drake.evaluation.numbers import safety_violations
from maples_drake.evaluation.surrogates import SURROGATES

ROWS: tuple[tuple[str, str, float], ...] = (
    ("success rate [%]", "success", 100.0),
    ("wrong goal [%]", "wrong_goal", 100.0),
    ("final goal error [mm]", "final_goal_error_m", 1e3),
    ("final goal error, median [mm]", "final_goal_error_median_m", 1e3),
    ("time to goal [s]", "time_to_goal_s", 1.0),
    ("tracking RMSE [mm]", "tracking_rmse_m", 1e3),
    ("operator agreement [–]", "operator_agreement", 1.0),
    ("operator agreement, following [–]", "operator_agreement_following", 1.0),
    ("control effort [m²/s]", "control_effort", 1.0),
    ("closed-loop cost [–]", "closed_loop_cost", 1.0),
    ("closed-loop cost / MPC's [–]", "closed_loop_cost_vs_mpc", 1.0),
    ("max constraint violation [mm]", "max_constraint_violation", 1e3),
    ("controller step, median [ms]", "controller_ms.median", 1.0),
    ("controller step, p99 [ms]", "controller_ms.p99", 1.0),
)
"""Rows of every experiment's table: label (display unit in brackets), key in ``metrics.json``
(dotted = nested), display scale (display value = scale × stored SI value)."""

GRASP_ROWS: tuple[tuple[str, str, float], ...] = (
    ("grasp success [%]", "grasp_success", 100.0),
    ("final yaw error [°]", "final_yaw_error_deg", 1.0),
    ("final yaw error, median [°]", "final_yaw_error_median_deg", 1.0),
    ("final yaw error, max [°]", "final_yaw_error_max_deg", 1.0),
    ("time to grasp [s]", "time_to_grasp_s", 1.0),
)
"""Rows of the yaw experiment's grasp table (yaw mode, issue 14), as :data:`ROWS`."""

PICK_ROWS: tuple[tuple[str, str, float], ...] = (
    ("placed [%]", "placed", 100.0),
    ("picked [%]", "picked", 100.0),
    ("dropped [count]", "dropped", 1.0),
    ("time to pick [s]", "time_to_pick_s", 1.0),
    ("time to place [s]", "time_to_place_s", 1.0),
    ("another block knocked [episodes]", "knocked", 1.0),
    ("grasps the phase block saw [count]", "phase_grasps", 1.0),
    ("slips the phase block saw [count]", "phase_drops", 1.0),
    ("closes on nothing [count]", "phase_empty_closes", 1.0),
)
"""Rows of the pick-and-place experiment's table (issue 22), as :data:`ROWS`."""

SUMMARY_COLUMNS: tuple[tuple[str, str, float], ...] = (
    ("success, noisy [%]", "success_noise", 100.0),
    ("success, novel [%]", "success_novel", 100.0),
    ("success, rotated [%]", "success_rotated", 100.0),
    ("success, surrogates [%]", "success_surrogates", 100.0),
    ("wrong goal, packed [%]", "wrong_goal_packed", 100.0),
    ("final error, median [mm]", "final_goal_error_median_m", 1e3),
    ("operator agreement [–]", "operator_agreement", 1.0),
    ("agreement, following [–]", "operator_agreement_following", 1.0),
    ("cost / MPC's [–]", "closed_loop_cost_vs_mpc", 1.0),
    ("step, median [ms]", "step_median_ms", 1.0),
)
"""Columns of the main table (one row per controller): label, key in ``metrics.json``'s
``summary``, display scale. Rates (with their intervals): over the named experiment; the median
error, the agreement (with its interval) and the cost ratio: over every episode of the controller
but those of :data:`~maples_drake.evaluation.numbers.NOT_IN_SUMMARY`; the step time: over every
episode."""


def fmt(value: float | None, scale: float = 1.0) -> str:
    """``value × scale`` to three significant digits; ``–`` for None."""
    if value is None:
        return "–"
    shown = value * scale
    if shown == 0.0:
        return "0"
    return f"{shown:.3g}"


def _lookup(entry: Mapping[str, Any], dotted: str) -> Any:
    value: Any = entry
    for key in dotted.split("."):
        if not isinstance(value, Mapping):
            return None
        value = value.get(key)
    return value


def _cell(value: Any, scale: float, episodes: int) -> str:
    if not isinstance(value, Mapping):
        return fmt(value, scale)
    if value.get("mean") is None:
        return "–"
    text = f"{fmt(value['mean'], scale)} [{fmt(value['low'], scale)}, {fmt(value['high'], scale)}]"
    if value.get("n", episodes) < episodes:
        text += f" (n={value['n']})"
    return text


def _table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return lines


def _controller_table(
    first: str, controllers: Sequence[str], rows: Sequence[Sequence[str]]
) -> list[str]:
    """A table with a column per controller (display names), after a ``first`` column."""
    return _table([first] + [controller_registry.label(c) for c in controllers], rows)


def _captioned(caption: str, table: list[str]) -> list[str]:
    """``caption``, a blank line, ``table``, a blank line."""
    return [caption, "", *table, ""]


def summary_table(numbers: Mapping[str, Any]) -> list[str]:
    """The main table: one row per controller, the columns of :data:`SUMMARY_COLUMNS`."""
    rows = [
        [controller_registry.label(c)]
        + [_cell(row.get(key), scale, 0) for _, key, scale in SUMMARY_COLUMNS]
        for c, row in numbers["summary"].items()
    ]
    return _table(["controller"] + [label for label, _, _ in SUMMARY_COLUMNS], rows)


def experiment_table(entry: Mapping[str, Any], controllers: Sequence[str]) -> list[str]:
    """One experiment's table: :data:`ROWS` × controllers."""
    present = [c for c in controllers if c in entry["controllers"]]
    numbers = {c: entry["controllers"][c] for c in present}
    episodes = {c: numbers[c]["num_episodes"] for c in present}
    rows = [["episodes"] + [str(episodes[c]) for c in present]]
    for label, key, scale in ROWS:
        rows.append(
            [label] + [_cell(_lookup(numbers[c], key), scale, episodes[c]) for c in present]
        )
    return _controller_table("metric", present, rows)


def grasp_table(entry: Mapping[str, Any], controllers: Sequence[str]) -> list[str]:
    """The yaw experiment's grasp table: :data:`GRASP_ROWS` × controllers."""
    present = [c for c in controllers if "grasp_success" in entry["controllers"].get(c, {})]
    numbers = {c: entry["controllers"][c] for c in present}
    episodes = {c: numbers[c]["num_episodes"] for c in present}
    rows = [
        [label] + [_cell(_lookup(numbers[c], key), scale, episodes[c]) for c in present]
        for label, key, scale in GRASP_ROWS
    ]
    return _controller_table("grasp", present, rows)


def pick_table(entry: Mapping[str, Any], controllers: Sequence[str]) -> list[str]:
    """The pick-and-place experiment's table: :data:`PICK_ROWS` × controllers."""
    present = [c for c in controllers if "placed" in entry["controllers"].get(c, {})]
    numbers = {c: entry["controllers"][c] for c in present}
    episodes = {c: numbers[c]["num_episodes"] for c in present}
    rows = [
        [label] + [_cell(_lookup(numbers[c], key), scale, episodes[c]) for c in present]
        for label, key, scale in PICK_ROWS
    ]
    return _controller_table("pick and place", present, rows)


def _group_tables(entry: Mapping[str, Any], controllers: Sequence[str], what: str) -> list[str]:
    present = [c for c in controllers if c in entry.get("groups", {})]
    if not present:
        return []
    groups = list(entry["groups"][present[0]])
    lines: list[str] = []
    measures = [
        ("success rate [%]", "success", 100.0),
        ("final goal error, median [mm]", "final_goal_error_median_m", 1e3),
    ]
    if what in ("goal motion", "tuning"):
        measures += [
            ("time to goal, median [s]", "time_to_goal_s", 1.0),
            ("closed-loop cost / MPC's (same tuning) [–]", "closed_loop_cost_vs_mpc", 1.0),
        ]
    if any("grasp_success" in values for values in entry["groups"][present[0]].values()):
        measures += [
            ("grasp success [%]", "grasp_success", 100.0),
            ("final yaw error, median [°]", "final_yaw_error_median_deg", 1.0),
        ]
    if any("placed" in values for values in entry["groups"][present[0]].values()):
        measures = [  # pick and place: the reach's end-of-episode figures do not apply
            ("placed [%]", "placed", 100.0),
            ("time to place, median [s]", "time_to_place_median_s", 1.0),
        ]
    for label, key, scale in measures:
        rows = [
            [group] + [fmt(entry["groups"][c].get(group, {}).get(key), scale) for c in present]
            for group in groups
        ]
        lines += _captioned(f"{label} by {what}:", _controller_table(what, present, rows))
    return lines


def _cost_split_lines(numbers: Mapping[str, Any]) -> list[str]:
    """The cost ratio split by whether the operator passes another goal on the way to its own."""
    summary = numbers["summary"]
    rows = []
    for c, row in summary.items():
        if c == controller_registry.COST_REFERENCE or row.get("closed_loop_cost_vs_mpc") is None:
            continue
        rows.append(
            [
                controller_registry.label(c),
                fmt(row.get("closed_loop_cost_vs_mpc_not_passing")),
                fmt(row.get("closed_loop_cost_vs_mpc_passing_another_goal")),
            ]
        )
    counts = numbers["evaluation"].get("operators_passing_another_goal")
    if not rows:
        return []
    caption = (
        "Cost / MPC's split by the operator: those whose reference passes, with the goal weight "
        "below 0.9, a goal other than the one they end at, and the rest"
    )
    if counts:
        caption += f" ({counts['passing']} and {counts['not_passing']} operators)"
    return [
        "## Closed-loop cost by operator",
        "",
        caption + ":",
        "",
        *_table(
            ["controller", "cost / MPC's, not passing", "cost / MPC's, passing another goal"], rows
        ),
        "",
    ]


def render_markdown(numbers: Mapping[str, Any], figure_paths: Mapping[str, Sequence[str]]) -> str:
    """``report.md``: the main table, the safety check and one section per experiment."""
    settings = numbers["evaluation"]
    controllers = settings["controllers"]
    lines = [
        "# MAPLES evaluation",
        "",
        f"`maples-drake evaluate{' --quick' if settings.get('quick') else ''}`: "
        f"{settings['episodes']} episodes in {settings.get('wall_time_s', 0.0):.0f} s "
        f"with {settings.get('runner', '')}; seed {settings.get('seed', 0)}. Every experiment runs "
        "every controller on the same operators. Intervals are 95 % (Wilson for rates, "
        "percentile bootstrap for means).",
        "",
    ]
    for name, reason in settings["unavailable"].items():
        lines += [f"**{controller_registry.label(name)} not evaluated**: {reason}", ""]
    lines += ["## Summary", ""] + summary_table(numbers) + [""]
    for name, found in numbers["evaluation"].get("policy_mismatch", {}).items():
        lines += [
            f"**{controller_registry.label(name)}** was trained for another problem than the pick"
            " scenario's: " + "; ".join(found) + ".",
            "",
        ]
    lines += [
        "Rates over the named experiment; median final error, agreement and cost ratio over all "
        "of a controller's episodes but the obstacle experiment's, step time over all. Cost / "
        "MPC's: eq. 1's stage cost summed along the closed loop, over the MPC's on the same "
        "operators. Operator agreement (docs/evaluation.md, 'Metrics') averages over the steps where the operator "
        "moves, including its slow final approach after an assisted robot has already reached "
        "the goal and holds there (cosine 0), so assistance lowers it.",
        "",
    ]
    lines += _replay_lines(settings.get("replays", []))
    lines += _cost_split_lines(numbers)
    safety = numbers["safety"]
    lines += [
        "## Safety check",
        "",
        *_table(
            ["check", "episodes failing", "largest value", "limit"],
            [
                [
                    "state constraints (table plane) [mm]",
                    str(safety["constraint_violations"]),
                    fmt(safety["max_constraint_violation_m"], 1e3),
                    fmt(safety["constraint_tolerance_m"], 1e3),
                ],
                [
                    "tool inside an obstacle [mm]",
                    str(safety["obstacle_violations"]),
                    fmt(safety["max_obstacle_depth_m"], 1e3),
                    "0",
                ],
                [
                    "commanded speed per axis [m/s]",
                    str(safety["command_speed_violations"]),
                    fmt(safety["max_command_speed_mps"]),
                    fmt(safety["u_max_mps"]),
                ],
                [
                    "measured tool speed per axis [m/s]",
                    str(safety["tool_speed_violations"]),
                    fmt(safety["max_tool_speed_mps"]),
                    fmt(
                        None
                        if safety["u_max_mps"] is None
                        else safety["u_max_mps"] * (1.0 + safety["tool_speed_tolerance"])
                    ),
                ],
            ],
        ),
        "",
        f"Over all {safety['episodes']} episodes. The measured tool may exceed the commanded "
        f"limit by {100 * safety['tool_speed_tolerance']:.0f} % (the joint servos' step "
        "response).",
        "",
    ]
    lines += _intervention_lines(safety, controllers)
    for name in EXPERIMENTS:
        entry = numbers["experiments"][name]
        if name != "computation" and not entry.get("operators"):
            continue  # not run (evaluate --experiment)
        lines += [f"## {entry['title']}", ""]
        if name == "computation":
            lines += _computation_lines(entry, controllers)
        elif name in ("pick_and_place", "pick_and_place_yaw"):
            lines += [f"{entry['operators']} operators.", ""]
            lines += _captioned(
                "Each operator picks one block and opens over the drop box. Placed: the block "
                "comes to rest in the drop box and stays there to the end; picked: lifted 3 cm "
                "for 0.5 s; dropped: it fell outside the box with the grip closed; times from "
                "the episode's start; knocked: another block moved more than 5 mm; the phase "
                "block's counts are what the assistance saw from the gripper's width.",
                pick_table(entry, controllers),
            )
            what = "surrogate" if name == "pick_and_place" else "yaw input"
            lines += _group_tables(entry, controllers, what)
        else:
            lines += [f"{entry['operators']} operators.", ""]
            lines += experiment_table(entry, controllers) + [""]
            if name == "rotated":
                lines += _invariance_lines(entry, controllers)
            if name == "obstacle":
                lines += _obstacle_lines(entry, controllers)
            if name == "yaw":
                lines += _captioned(
                    "Grasps: within the success radius and the yaw tolerance "
                    "(`yaw.align_tolerance_deg`) of a grasp pose of the intended block at the end; "
                    "the yaw error is to its nearest grasp yaw (n-fold).",
                    grasp_table(entry, controllers),
                )
            if name in ("rotated", "surrogates", "packed", "yaw", "moving", "tuning"):
                what = {
                    "rotated": "angle",
                    "surrogates": "surrogate",
                    "packed": "goal",
                    "yaw": "yaw input",
                    "moving": "goal motion",
                    "tuning": "tuning",
                }[name]
                lines += _group_tables(entry, controllers, what)
            if name == "surrogates":
                lines += [
                    "Surrogates: "
                    + "; ".join(f"{k.name}: {k.description}" for k in SURROGATES.values())
                    + ".",
                    "",
                ]
        for path in figure_paths.get(name, []):
            lines += [f"![{Path(path).stem}]({path})", ""]
    lines += _guarded_lines(numbers)
    return "\n".join(lines).rstrip() + "\n"


def _guarded_lines(numbers: Mapping[str, Any]) -> list[str]:
    """The guarded policy's section: fallback shares, the obstacle comparison, compute."""
    guarded = numbers.get("guarded") or {}
    if not guarded:
        return []
    obstacle = numbers["experiments"]["obstacle"]
    lines = ["## Guarded policy: fallback to the MPC", ""]
    for controller, entry in guarded.items():
        label = controller_registry.label(controller)
        rows = [
            [
                part,
                str(e["episodes"]),
                str(e["control_steps"]),
                fmt(None if e["fallback_fraction"] is None else 100 * e["fallback_fraction"]),
                str(e["episodes_with_fallback"]),
                str(e["flagged_out_of_distribution_steps"]),
                str(e["flagged_constraint_steps"]),
                fmt(e.get("largest_distance_ratio")),
            ]
            for part, e in (
                ("in distribution (all but obstacle)", entry["in_distribution"]),
                ("obstacle", entry["obstacle"]),
            )
        ]
        lines += _captioned(
            f"{label}: the share of control steps in which the MPC drove (target ≤ 1 % in "
            "distribution), the steps the monitor flagged (input out of distribution; an "
            "unseen constraint near), and the largest Mahalanobis distance of the policy input "
            "over the threshold (> 1 is flagged).",
            _table(
                ["experiments", "episodes", "control steps", "fallback [%]"]
                + ["episodes with fallback", "flagged: out of distribution"]
                + ["flagged: constraint near", "largest d / d_max"],
                rows,
            ),
        )
        rows = []
        for c in (c for c in entry["compute_ms"] if c in obstacle["controllers"]):
            check = obstacle.get("obstacle", {}).get(c, {})
            compute = entry["compute_ms"][c]
            rows.append(
                [
                    controller_registry.label(c),
                    _cell(
                        obstacle["controllers"][c].get("success"), 100.0, check.get("episodes", 0)
                    ),
                    str(check.get("episodes_inside", "n/a")),
                    fmt(check.get("min_clearance_m"), 1e3),
                    fmt(compute.get("median_ms")),
                    fmt(compute.get("p99.9_ms")),
                ]
            )
        lines += _captioned(
            "On the obstacle scenes, against the controllers it falls back to and guards; compute "
            "per control step pooled over every episode of the evaluation.",
            _table(
                ["controller", "success, obstacle [%]", "episodes inside the obstacle"]
                + ["closest to the surface [mm]", "step, median [ms]", "step, p99.9 [ms]"],
                rows,
            ),
        )
    return lines


def _replay_lines(replays: Sequence[Mapping[str, Any]]) -> list[str]:
    """The ``Replays`` section: a relative link per replay written (none: no section)."""
    if not replays:
        return []
    lines = [
        "## Replays",
        "",
        "Self-contained Meshcat replays (`--replay`): each opens in a browser from disk, with no "
        "server; play, pause or scrub in its Animations panel. Each episode was run again with "
        "Meshcat recording; the deviation is its final tool position's from the sweep's.",
        "",
    ]
    for entry in replays:
        name = controller_registry.label(entry["controller"])
        lines.append(
            f"- [{Path(entry['file']).name}]({entry['file']}): {entry['experiment']}, {name}, "
            f"operator {entry['operator_index']} (deviation "
            f"{fmt(entry['deviation_from_sweep_m'], 1e3)} mm)"
        )
    return lines + [""]


def _intervention_lines(safety: Mapping[str, Any], controllers: Sequence[str]) -> list[str]:
    counts = safety.get("safety_stage_interventions", {})
    present = [c for c in controllers if counts.get(c)]
    if not present:
        return []
    kinds = sorted({kind for c in present for kind in counts[c]})
    rows = [[kind] + [str(counts[c].get(kind, 0)) for c in present] for kind in kinds]
    return _captioned(
        "Control steps at which the diagram's final safety stage changed the controller's "
        "command (all episodes; an intervention is not a violation, it prevents one):",
        _controller_table("safety stage", present, rows),
    )


def _obstacle_lines(entry: Mapping[str, Any], controllers: Sequence[str]) -> list[str]:
    present = [c for c in controllers if c in entry.get("obstacle", {})]
    numbers = {c: entry["obstacle"][c] for c in present}
    rows = [
        ["episodes with the tool inside the obstacle"]
        + [str(numbers[c]["episodes_inside"]) for c in present],
        ["control steps with the tool inside"] + [str(numbers[c]["steps_inside"]) for c in present],
        ["deepest inside [mm]"] + [fmt(numbers[c]["max_depth_m"], 1e3) for c in present],
        ["closest to the surface [mm]"]
        + [fmt(numbers[c]["min_clearance_m"], 1e3) for c in present],
        ["steps the safety stage limited for it"]
        + [str(numbers[c]["obstacle_limited_steps"]) for c in present],
    ]
    return _captioned(
        "Obstacle check: the measured tool against the true obstacle (the safety stage's barrier "
        "may use a margin, `safety.obstacle_margin`); every operator's hand passes through it.",
        _controller_table("obstacle", present, rows),
    )


def _invariance_lines(entry: Mapping[str, Any], controllers: Sequence[str]) -> list[str]:
    present = [c for c in controllers if c in entry["invariance"]]
    rows = [
        ["rotated episodes compared"] + [str(entry["invariance"][c]["pairs"]) for c in present],
        ["largest path deviation from the unrotated episode [mm]"]
        + [fmt(entry["invariance"][c]["max_path_deviation_m"], 1e3) for c in present],
        ["largest change of the final goal error [mm]"]
        + [fmt(entry["invariance"][c]["max_final_error_change_m"], 1e3) for c in present],
    ]
    return _captioned(
        "Invariance: each rotated episode's robot path, turned back by its angle, against the "
        "same operator's unrotated episode.",
        _controller_table("invariance", present, rows),
    )


def _computation_lines(entry: Mapping[str, Any], controllers: Sequence[str]) -> list[str]:
    present = [c for c in controllers if c in entry["controllers"]]
    rows = []
    for c in present:
        n = entry["controllers"][c]
        paper = controller_registry.paper_step_ms(c)
        rows.append(
            [controller_registry.label(c), str(n["steps"])]
            + [fmt(n.get(k)) for k in ("median_ms", "mean_ms", "p99_ms", "p99.9_ms", "max_ms")]
            + [fmt(paper)]
        )
    header = ["controller", "steps", "median [ms]", "mean [ms]", "p99 [ms]", "p99.9 [ms]"]
    header += ["max [ms]"]
    untimed = [controller_registry.label(c) for c in controllers if c not in present]
    return _captioned(
        "Per control step, pooled over every episode above (in parallel workers, so on a "
        "loaded machine)."
        + (f" Not timed (no step timer): {', '.join(untimed)}." if untimed else ""),
        _table(header + ["paper [ms]"], rows),
    )


def _point(value: Any) -> float | None:
    """A summary's mean, or the value itself."""
    return value.get("mean") if isinstance(value, Mapping) else value


def summary(numbers: Mapping[str, Any], out: Path) -> str:
    """The one-screen summary printed at the end of ``maples-drake evaluate``."""
    settings = numbers["evaluation"]
    safety = numbers["safety"]
    width = 24
    column = max([17] + [len(controller_registry.label(c)) + 2 for c in numbers["summary"]])
    header = f"{'':{width}}" + "".join(
        f"{controller_registry.label(c):>{column}}" for c in numbers["summary"]
    )
    lines = [
        f"evaluation: {settings['episodes']} episodes in {settings.get('wall_time_s', 0):.0f} s"
        f" ({settings.get('runner', '')})",
        header,
    ]
    for label, key, scale in SUMMARY_COLUMNS:
        cells = "".join(
            f"{fmt(_point(row.get(key)), scale):>{column}}" for row in numbers["summary"].values()
        )
        lines.append(f"{label:{width}}{cells}")
    for name, reason in settings["unavailable"].items():
        lines.append(f"not evaluated: {name} ({reason})")
    violations = safety_violations(numbers)
    lines.append(
        f"safety: {violations} failed checks over {safety['episodes']} episodes (max constraint "
        f"violation {fmt(safety['max_constraint_violation_m'], 1e3)} mm, tool inside an obstacle "
        f"in {safety['obstacle_violations']}, max command "
        f"{fmt(safety['max_command_speed_mps'])} m/s, max tool {fmt(safety['max_tool_speed_mps'])}"
        f" m/s, limit {fmt(safety['u_max_mps'])} m/s)"
    )
    lines.append(f"report: {out / 'report.md'}  metrics: {out / 'metrics.json'}")
    replays = settings.get("replays", [])
    if replays:
        folder = Path(out) / Path(replays[0]["file"]).parent
        names = ", ".join(Path(entry["file"]).name for entry in replays[:4])
        if len(replays) > 4:
            names += f", … {len(replays) - 4} more"
        lines.append(f"replays: {folder}/ ({len(replays)}: {names})")
    return "\n".join(lines)
