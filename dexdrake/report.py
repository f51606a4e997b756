"""Reports of `dexdrake evaluate`: the paper-style per-object success table (markdown, CSV), the
results JSON, a per-trial CSV and a bar chart of the average success per method (PNG, matplotlib Agg).

The input is the results document of `dexdrake.evaluation.run_protocol` (keys ``average_success``,
``std``, ``per_object``, ``seeds``, ``methods``, ``objects``, optional ``metrics``); success values are
fractions in [0, 1], printed as percentages.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
from pathlib import Path

JSON_FILE = "sim_benchmark.json"
MARKDOWN_FILE = "per_object.md"
CSV_FILE = "per_object.csv"
CHART_FILE = "success.png"
TRIALS_FILE = "trials.csv"
TRIAL_COLUMNS = ("seed", "object", "trial", "method", "outcome", "success", "score", "object_rise",
                 "stable_pose_index", "yaw", "num_points", "wall_time", "note")
# MAGD / coverage columns of the ablation table: (key in MagdResult.to_dict(), header, scale, format).
METRIC_COLUMNS = (
    ("translation_mean", "translation (cm, mean)", 100.0, "{:.2f}"),
    ("rotation_mean", "rotation (deg, mean)", 180.0 / math.pi, "{:.1f}"),
    ("joints_mean", "joints (rad, mean)", 1.0, "{:.3f}"),
    ("translation_squared_sum", "Σ translation² (m²)", 1.0, "{:.4g}"),
    ("rotation_sum", "Σ rotation (rad)", 1.0, "{:.4g}"),
    ("joints_squared_sum", "Σ joints² (rad²)", 1.0, "{:.4g}"),
    ("coverage", "coverage (%)", 100.0, "{:.2f}"),
)


def _percent(value) -> str:
    return "n/a" if value is None or (isinstance(value, float) and math.isnan(value)) else f"{100.0 * value:.1f}"


def per_object_rows(results: dict) -> list[list]:
    """Rows [object, fraction per method...] plus a final ["average", ...] row (fractions)."""
    methods = results["methods"]
    rows = [[name] + [results["per_object"][name][m] for m in methods] for name in results["objects"]]
    rows.append(["average"] + [results["average_success"][m] for m in methods])
    return rows


def markdown_table(results: dict) -> str:
    """The per-object success table (percent), an average ± std row, and the ablation table if any."""
    methods = results["methods"]
    seeds = results.get("seeds", [])
    lines = [
        f"# Simulated grasp success ({results.get('trials_per_object', '?')} trials per object and seed, "
        f"seeds {', '.join(str(s) for s in seeds)})",
        "",
        "| object | " + " | ".join(methods) + " |",
        "|---|" + "---:|" * len(methods),
    ]
    for row in per_object_rows(results)[:-1]:
        lines.append(f"| {row[0]} | " + " | ".join(_percent(v) for v in row[1:]) + " |")
    average = " | ".join(f"**{_percent(results['average_success'][m])}** ± {_percent(results['std'][m])}"
                         for m in methods)
    lines.append(f"| **average** | {average} |")
    if "average_success_rise" in results:
        lines.append("| paper's criterion (rose > 15 cm) | "
                     + " | ".join(_percent(results["average_success_rise"][m]) for m in methods) + " |")
    lines += ["", "Success in percent (outcome `lifted`: rose >= 15 cm and held); the average row is the mean "
              "over seeds ± the standard deviation over seeds (ddof 1); the last row counts every trial "
              "whose object rose more than 15 cm, the paper's own criterion."]
    metrics = results.get("metrics")
    if metrics:
        lines += ["", "## MAGD and coverage (split "
                  f"{next(iter(metrics.values())).get('split', '?')}, per-grasp means and the released code's sums)", "",
                  "| generator | " + " | ".join(header for _, header, _, _ in METRIC_COLUMNS) + " |",
                  "|---|" + "---:|" * len(METRIC_COLUMNS)]
        for name, values in metrics.items():
            cells = [fmt.format(values[key] * scale) for key, _, scale, fmt in METRIC_COLUMNS]
            lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def csv_table(results: dict) -> str:
    """object,<method>,... with success fractions; the last row is the average over seeds."""
    stream = io.StringIO()
    writer = csv.writer(stream, lineterminator="\n")
    writer.writerow(["object"] + list(results["methods"]))
    for row in per_object_rows(results):
        writer.writerow([row[0]] + [f"{v:.6f}" for v in row[1:]])
    return stream.getvalue()


def trials_csv(records: list[dict]) -> str:
    stream = io.StringIO()
    writer = csv.DictWriter(stream, fieldnames=TRIAL_COLUMNS, extrasaction="ignore", lineterminator="\n")
    writer.writeheader()
    for record in records:
        writer.writerow({key: ("" if record.get(key) is None else record.get(key)) for key in TRIAL_COLUMNS})
    return stream.getvalue()


def bar_chart(results: dict, path) -> Path:
    """A PNG bar chart: average success (%) per method, error bars = std over seeds."""
    import matplotlib  # lazy: matplotlib.use("Agg") must come before the figure import

    matplotlib.use("Agg")
    from matplotlib.figure import Figure  # lazy: after matplotlib.use("Agg")

    methods = results["methods"]
    means = [100.0 * results["average_success"][m] for m in methods]
    spreads = [100.0 * results["std"][m] for m in methods]
    figure = Figure(figsize=(max(4.0, 1.2 * len(methods) + 1.5), 4.0), dpi=100)
    axes = figure.add_subplot(1, 1, 1)
    positions = range(len(methods))
    axes.bar(positions, means, yerr=spreads, capsize=4, color="#4c72b0")
    for x, value in zip(positions, means):
        axes.text(x, value + 1.0, f"{value:.1f}", ha="center", va="bottom", fontsize=8)
    axes.set_xticks(list(positions))
    axes.set_xticklabels(methods, rotation=20, ha="right", fontsize=8)
    axes.set_ylim(0, 105)
    axes.set_ylabel("success (%)")
    seeds = results.get("seeds", [])
    axes.set_title(f"{len(results['objects'])} objects x {results.get('trials_per_object', '?')} trials, "
                   f"{len(seeds)} seed(s)", fontsize=9)
    figure.tight_layout()
    path = Path(path)
    temporary = path.with_name(f".{path.name}.tmp")  # never a half-written chart
    figure.savefig(temporary, format="png")
    os.replace(temporary, path)
    return path


def _write_text(path: Path, text: str) -> None:
    temporary = path.with_name(f".{path.name}.tmp")
    temporary.write_text(text, encoding="utf-8")
    os.replace(temporary, path)


def to_json_text(results: dict) -> str:
    """The results document as JSON (NaN written as null)."""
    def clean(value):
        if isinstance(value, float) and math.isnan(value):
            return None
        if isinstance(value, dict):
            return {str(k): clean(v) for k, v in value.items()}
        if isinstance(value, (list, tuple)):
            return [clean(v) for v in value]
        return value

    return json.dumps(clean(results), indent=2) + "\n"


def write_report(results: dict, directory, records: list[dict] | None = None) -> dict[str, Path]:
    """Write sim_benchmark.json, per_object.md, per_object.csv, success.png (and trials.csv when
    `records` are given) into `directory` (created); -> {file kind: path}."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    paths = {"json": directory / JSON_FILE, "markdown": directory / MARKDOWN_FILE,
             "csv": directory / CSV_FILE, "chart": directory / CHART_FILE}
    _write_text(paths["json"], to_json_text(results))
    _write_text(paths["markdown"], markdown_table(results))
    _write_text(paths["csv"], csv_table(results))
    bar_chart(results, paths["chart"])
    if records is not None:
        paths["trials"] = directory / TRIALS_FILE
        _write_text(paths["trials"], trials_csv(records))
    return paths
