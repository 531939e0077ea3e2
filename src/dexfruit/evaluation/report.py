"""`dexfruit report`: evaluations as the paper's Table I, its results chart and a web page.

Input: folders written by `dexfruit evaluate` (one method on one fruit kind each). Output,
all in one folder that works offline: ``table1.md`` and ``table1.csv`` (Table I's layout:
success, % stiffness and % bruise per fruit and method, the paper's own figures beside
ours), ``success_by_size.png`` and ``damage.png`` (the paper's results chart: success per
size class with 95 % intervals; stiffness kept and bruise after the regrasps), the clips
each evaluation filmed, and ``index.html`` with all of it and where every number came from.
A start-spread world's report also shows success against where the fruit stood
(``success_by_offset.png``).
"""

from __future__ import annotations

import csv
import html
import io
import json
import shutil
from dataclasses import dataclass
from pathlib import Path

from dexfruit.evaluation.config import PAPER_TRIALS
from dexfruit.evaluation.protocol import format_failures, format_rate, format_regrasp
from dexfruit.files import atomic_output

PAPER_TABLE_I = {
    "dexfruit": {
        ("strawberry", "success"): 95.0,
        ("strawberry", "stiffness"): 80.0,
        ("strawberry", "bruise"): 0.00,
        ("tomato", "success"): 100.0,
        ("tomato", "stiffness"): 95.0,
        ("blackberry", "success"): 80.0,
    },
    "touch": {
        ("strawberry", "success"): 91.0,
        ("strawberry", "stiffness"): 78.0,
        ("strawberry", "bruise"): -1.75,
        ("tomato", "success"): 100.0,
        ("tomato", "stiffness"): 93.0,
        ("blackberry", "success"): 55.0,
    },
    "vision": {
        ("strawberry", "success"): 67.0,
        ("strawberry", "stiffness"): 29.0,
        ("strawberry", "bruise"): 14.61,
        ("tomato", "success"): 69.0,
        ("tomato", "stiffness"): 77.0,
        ("blackberry", "success"): 58.0,
    },
}
"""The paper's Table I (real fruit, %): its bruise is FruitSplat's before/after change, ours
the simulator's true bruised surface."""
COLUMNS = [
    ("strawberry", "success"),
    ("strawberry", "stiffness"),
    ("strawberry", "bruise"),
    ("tomato", "success"),
    ("tomato", "stiffness"),
    ("blackberry", "success"),
]
"""Table I's columns, in its order."""
LOWER_IS_BETTER = {"bruise"}
LABELS = {
    "dexfruit": "Ours (dexfruit switch)",
    "touch": "Touch",
    "vision": "Vision",
    "vision_touch": "Vision+Touch*",
    "state": "Privileged state",
    "expert": "Expert (teleop reference)",
    "scripted": "Scripted tactile grasp",
    "scripted-fixed": "Scripted fixed width",
}
"""How a method (policy variant or scripted controller) is named on the page."""


@dataclass(frozen=True)
class Evaluation:
    """One `dexfruit evaluate` folder, read back."""

    path: Path
    method: str
    """The policy variant or controller name (a key of `LABELS`)."""
    summary: dict

    @property
    def fruit(self) -> str:
        return self.summary["fruit"]

    @property
    def label(self) -> str:
        return LABELS.get(self.method, self.method)

    @property
    def start_spread(self) -> float:
        """The world's `RolloutConfig.start_spread` (m); 0 is the paper's fixed start place
        (also for summaries written before the option existed)."""
        rollout = self.summary.get("provenance", {}).get("config", {}).get("rollout", {})
        return rollout.get("start_spread", 0.0)


def load_evaluation(path: str | Path) -> Evaluation:
    path = Path(path)
    file = path / "summary.json"
    if not file.is_file():
        raise ValueError(f"{path} holds no summary.json; run `dexfruit evaluate --out {path}`")
    summary = json.loads(file.read_text())
    checkpoint = summary["provenance"].get("checkpoint")
    method = checkpoint["variant"] if checkpoint else summary["method"]
    return Evaluation(path, method, summary)


def cell_value(evaluation: Evaluation, metric: str) -> float | None:
    """A Table I number (%) of one evaluation: fresh-fruit success, or stiffness kept and
    bruise after its regrasps."""
    s = evaluation.summary
    if metric == "success":
        return None if s["success_rate"] is None else 100.0 * s["success_rate"]
    return s["stiffness_pct"] if metric == "stiffness" else s["bruise_pct"]


def table_rows(evaluations: list[Evaluation]) -> list[dict]:
    """One row per (method, fruit, metric) that was measured or is in the paper."""
    rows = []
    for e in evaluations:
        for fruit, metric in COLUMNS:
            if fruit != e.fruit:
                continue
            value = cell_value(e, metric)
            ci = e.summary["success_ci95"] if metric == "success" else None
            rows.append(
                {
                    "method": e.method,
                    "fruit": fruit,
                    "metric": metric,
                    "value_pct": value,
                    "ci95_low_pct": None if not ci else 100.0 * ci[0],
                    "ci95_high_pct": None if not ci else 100.0 * ci[1],
                    "successes": e.summary["successes"] if metric == "success" else None,
                    "attempts": e.summary["attempts"] if metric == "success" else None,
                    # the paper's figures belong to its world: the fruit at one place
                    "paper_pct": None
                    if e.start_spread
                    else PAPER_TABLE_I.get(e.method, {}).get((fruit, metric)),
                    "evaluation": str(e.path),
                }
            )
    return rows


def _check_unique(evaluations: list[Evaluation]) -> None:
    worlds = {e.start_spread: e.path for e in evaluations}
    if len(worlds) > 1:
        listed = ", ".join(f"{path}: {spread} m" for spread, path in worlds.items())
        raise ValueError(
            f"these evaluations ran in different worlds (start spread {listed}); "
            "give one world per report"
        )
    seen: dict[tuple[str, str], Path] = {}
    for e in evaluations:
        key = (e.method, e.fruit)
        if key in seen:
            raise ValueError(
                f"{seen[key]} and {e.path} both evaluate {e.method} on {e.fruit}; "
                "give one evaluation per method and fruit"
            )
        seen[key] = e.path


def _best(rows: list[dict]) -> set[tuple[str, str, str]]:
    """(method, fruit, metric) of the best measured value per column (ties all best)."""
    best = set()
    for fruit, metric in COLUMNS:
        cells = [r for r in rows if (r["fruit"], r["metric"]) == (fruit, metric)]
        values = [r["value_pct"] for r in cells if r["value_pct"] is not None]
        if len(values) < 2:
            continue
        top = min(values) if metric in LOWER_IS_BETTER else max(values)
        best |= {(r["method"], fruit, metric) for r in cells if r["value_pct"] == top}
    return best


def _cell(row: dict | None, bold: bool) -> str:
    if row is None or row["value_pct"] is None:
        return "-"
    digits = 2 if row["metric"] == "bruise" else 0
    text = f"{row['value_pct']:.{digits}f} %"
    if row["attempts"]:
        text += f" ({row['successes']}/{row['attempts']})"
    if bold:
        text = f"**{text}**"
    if row["paper_pct"] is not None:
        text += f" [paper {row['paper_pct']:.{digits}f} %]"
    return text


def table1_markdown(evaluations: list[Evaluation], rows: list[dict]) -> str:
    """Table I's layout: a row per method, success / stiffness / bruise per fruit."""
    index = {(r["method"], r["fruit"], r["metric"]): r for r in rows}
    best = _best(rows)
    header = " | ".join(f"{fruit} {metric}" for fruit, metric in COLUMNS)
    lines = [f"| method | {header} |", "|---" * (len(COLUMNS) + 1) + "|"]
    for method in dict.fromkeys(e.method for e in evaluations):
        cells = [_cell(index.get((method, f, m)), (method, f, m) in best) for f, m in COLUMNS]
        lines.append(f"| {LABELS.get(method, method)} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _csv(rows: list[dict]) -> str:
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=list(rows[0]) if rows else ["method"])
    writer.writeheader()
    writer.writerows(rows)
    return buffer.getvalue()


def _figures(evaluations: list[Evaluation], out: Path) -> list[str]:
    """The paper's results chart: success per size with 95 % intervals (one panel per fruit),
    and stiffness kept and bruise after the regrasps. Returns the file names."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    fruits = list(dict.fromkeys(e.fruit for e in evaluations))
    methods = list(dict.fromkeys(e.method for e in evaluations))
    colours = {m: plt.get_cmap("tab10")(i) for i, m in enumerate(methods)}
    width = 0.8 / len(methods)
    fig, axes = plt.subplots(1, len(fruits), figsize=(4.5 * len(fruits), 3.6), squeeze=False)
    for ax, fruit in zip(axes[0], fruits, strict=True):
        runs = [e for e in evaluations if e.fruit == fruit]
        sizes = list(dict.fromkeys(s for e in runs for s in e.summary["sizes"]))
        for e in runs:
            i = methods.index(e.method)
            x = np.arange(len(sizes)) + (i - (len(methods) - 1) / 2) * width
            rates, low, high = [], [], []
            for size in sizes:
                fresh = e.summary["sizes"].get(size, {}).get("fresh")
                rate = fresh["success_rate"] if fresh and fresh["attempts"] else np.nan
                ci = fresh["success_ci95"] if fresh and fresh["attempts"] else [np.nan] * 2
                rates.append(100 * rate)
                low.append(100 * (rate - ci[0]))
                high.append(100 * (ci[1] - rate))
            ax.bar(
                x, rates, width, yerr=[low, high], capsize=3, label=e.label, color=colours[e.method]
            )
        ax.set_xticks(np.arange(len(sizes)), sizes)
        ax.set_ylim(0, 105)
        ax.set_title(f"{fruit}: fresh fruit picked and placed")
        ax.set_ylabel("success % (95 % CI)")
    axes[0][-1].legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    names = ["success_by_size.png"]
    fig.savefig(out / names[0], dpi=110)
    plt.close(fig)

    fig, (stiff, bruise) = plt.subplots(1, 2, figsize=(9, 3.6))
    x = np.arange(len(fruits))
    for e in evaluations:
        i = methods.index(e.method)
        at = fruits.index(e.fruit) + (i - (len(methods) - 1) / 2) * width
        label = e.label if e.fruit == fruits[0] or len(fruits) == 1 else None
        for ax, value in ((stiff, e.summary["stiffness_pct"]), (bruise, e.summary["bruise_pct"])):
            if value is not None:
                bars = ax.bar(at, value, width, color=colours[e.method], label=label)
                ax.bar_label(bars, fmt="%.2f" if ax is bruise else "%.1f", fontsize=7)
    for ax, title in (
        (stiff, "stiffness kept after the regrasps (%)"),
        (bruise, "true bruised surface after the regrasps (%)"),
    ):
        ax.set_xticks(x, fruits)
        ax.set_title(title, fontsize=10)
    stiff.set_ylim(0, 110)
    worst = max((e.summary["bruise_pct"] or 0.0 for e in evaluations), default=0.0)
    bruise.set_ylim(0, max(0.5, 1.25 * worst))  # an undamaged row still reads as 0
    for ax in (stiff, bruise):  # blackberries alone have no stiffness bars to name
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7, loc="lower right" if ax is stiff else "upper right")
            break
    fig.tight_layout()
    names.append("damage.png")
    fig.savefig(out / names[1], dpi=110)
    plt.close(fig)
    return names


OFFSET_BINS_MM = (0.0, 10.0, 20.0, 30.0, 45.0)
"""Edges of the start-offset rings (distance of the pedestal from the square's centre, mm);
the last ring holds the square's corners (up to 42 mm at a 30 mm spread)."""


def success_by_offset(e: Evaluation) -> list[tuple[int, int]] | None:
    """(placed, trials) of the fresh fruit per `OFFSET_BINS_MM` ring, from the records'
    ``start_offset_mm``; None for evaluations recorded before that field existed."""
    import numpy as np

    fresh = [r for r in read_records(e.path) if r["kind"] == "fresh"]
    if not fresh or any("start_offset_mm" not in r for r in fresh):
        return None
    distance = np.hypot(*np.array([r["start_offset_mm"] for r in fresh]).T)
    ring = np.digitize(distance, OFFSET_BINS_MM[1:-1])
    placed = np.array([r["success"] for r in fresh])
    return [
        (int(placed[ring == i].sum()), int((ring == i).sum()))
        for i in range(len(OFFSET_BINS_MM) - 1)
    ]


def read_records(folder: str | Path) -> list[dict]:
    """The per-episode records of a finished `dexfruit evaluate` folder, read only (the
    protocol's own `Records` also repairs a file cut short, which a report must not do)."""
    file = Path(folder) / "records.jsonl"
    if not file.is_file():
        raise ValueError(f"{folder} holds no records.jsonl; run `dexfruit evaluate --out {folder}`")
    return [json.loads(line) for line in file.read_text().splitlines()]


def _offset_section(evaluations: list[Evaluation], out: Path) -> str:
    """Start-spread worlds only: fresh-fruit success per ring of start offset, as a table and
    ``success_by_offset.png``. Touch cannot see the offset; vision can."""
    if not evaluations[0].start_spread:
        return ""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    esc = html.escape
    rings = [
        f"{a:.0f}-{b:.0f} mm" for a, b in zip(OFFSET_BINS_MM[:-1], OFFSET_BINS_MM[1:], strict=True)
    ]
    rows, missing = [], []
    several_fruits = len({e.fruit for e in evaluations}) > 1
    fig, ax = plt.subplots(figsize=(6, 4.2))
    for e in evaluations:
        counts = success_by_offset(e)
        if counts is None:
            missing.append(e.label)
            continue
        cells = "".join(f"<td>{k}/{n}</td>" if n else "<td>-</td>" for k, n in counts)
        rows.append(f"<tr><th>{esc(e.label)} ({esc(e.fruit)})</th>{cells}</tr>")
        ring = [i for i, (_, n) in enumerate(counts) if n]
        rate = [100 * counts[i][0] / counts[i][1] for i in ring]
        label = f"{e.label} ({e.fruit})" if several_fruits else e.label
        ax.plot(ring, rate, marker="o", label=label)
    ax.set_xticks(range(len(rings)), rings)
    ax.set_ylim(0, 105)
    ax.set_xlabel("pedestal's distance from the start square's centre")
    ax.set_ylabel("fresh fruit placed (%)")
    ax.set_title("success against where the fruit stood", fontsize=10)
    if rows:  # below the axes: no line hides behind it
        ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.2), ncol=3)
    fig.tight_layout()
    fig.savefig(out / "success_by_offset.png", dpi=110)
    plt.close(fig)
    note = (
        f"<p>Recorded before rollouts stored the start offset: {esc(', '.join(missing))}.</p>"
        if missing
        else ""
    )
    head = "".join(f"<th>{esc(r)}</th>" for r in rings)
    html_text = (
        "<h2>Success against where the fruit stood</h2><p>Fresh fruit placed per ring of the "
        "pedestal's distance from the start square's centre (placed/trials): touch alone "
        "cannot see that distance.</p>"
        f'<table id="offsets"><tr><th>method</th>{head}</tr>{"".join(rows)}</table>{note}'
        '<img src="success_by_offset.png" alt="success against start offset">'
    )
    return html_text


def _trimmed(e: Evaluation) -> list[str]:
    """How an evaluation departs from the paper's protocol."""
    config = e.summary["provenance"]["config"]
    notes = []
    if e.start_spread:
        notes.append(
            f"fruit anywhere within {1000 * e.start_spread:.0f} mm of the start square's "
            "centre (--start-spread; the paper's stands at one place)"
        )
    paper = PAPER_TRIALS.get(e.fruit)
    if paper is not None and config["trials"] != paper:
        notes.append(f"{config['trials']} regrasps per size (paper: {paper})")
    if not e.summary["complete"]:
        notes.append("incomplete: resume with the same `dexfruit evaluate` command")
    if config["rollout"]["samples"] != 1:
        notes.append(f"median of {config['rollout']['samples']} draws")
    return notes


def _page(
    evaluations: list[Evaluation],
    rows: list[dict],
    figures: list[str],
    clips,
    scans: str,
    offsets: str = "",
) -> str:
    """index.html: no scripts from elsewhere, every image a file beside it."""
    esc = html.escape
    index = {(r["method"], r["fruit"], r["metric"]): r for r in rows}
    best = _best(rows)
    head = "".join(f"<th>{esc(f)}<br>{esc(m)}</th>" for f, m in COLUMNS)
    body = []
    for method in dict.fromkeys(e.method for e in evaluations):
        cells = []
        for f, m in COLUMNS:
            text = _cell(index.get((method, f, m)), False)
            bold = (method, f, m) in best
            cells.append(f"<td>{'<b>' if bold else ''}{esc(text)}{'</b>' if bold else ''}</td>")
        body.append(f"<tr><th>{esc(LABELS.get(method, method))}</th>{''.join(cells)}</tr>")
    sizes = []
    for e in evaluations:
        for size, entry in e.summary["sizes"].items():
            failures = format_failures(entry["failures"])
            damage = format_regrasp(entry.get("regrasp"))
            sizes.append(
                f"<tr><td>{esc(e.label)}</td><td>{esc(e.fruit)}</td><td>{esc(size)}</td>"
                f"<td>{esc(format_rate(entry['fresh']))}</td><td>{esc(failures)}</td>"
                f"<td>{esc(damage)}</td></tr>"
            )
    provenance = []
    for e in evaluations:
        p = e.summary["provenance"]
        c = p["config"]
        checkpoint = p.get("checkpoint")
        source = (
            f"{checkpoint['path']} (step {checkpoint['step']}; data {checkpoint['data']}, "
            f"{checkpoint['data_episodes']} episodes)"
            if checkpoint
            else f"controller {c['rollout']['controller']}"
        )
        provenance.append(
            f"<tr><td>{esc(str(e.path))}</td><td>{esc(e.label)}</td><td>{esc(source)}</td>"
            f"<td>{c['rollout']['seed']}-{c['rollout']['seed'] + c['fresh']}; {c['fresh']} "
            f"fresh + {c['trials']} regrasps per size</td><td>{esc(p['cpu'])}</td>"
            f"<td>{esc(str(p['dexfruit']))} ({esc(str(p['commit']))})</td>"
            f"<td>{esc('; '.join(_trimmed(e)) or '-')}</td></tr>"
        )
    figures_html = "".join(f'<img src="{esc(n)}" alt="{esc(n)}">' for n in figures)
    clips_html = "".join(
        f'<figure><img src="{esc(name)}" alt="{esc(caption)}"><figcaption>{esc(caption)}'
        "</figcaption></figure>"
        for name, caption in clips or ()
    )
    world = ""
    if evaluations[0].start_spread:
        world = (
            f"<p><b>World: the fruit stands anywhere within "
            f"{1000 * evaluations[0].start_spread:.0f} mm of the start square's centre</b> "
            "(<code>--start-spread</code>), a harder world than the paper's, so the paper's "
            "figures are not shown beside ours.</p>"
        )
    if clips is None:
        clips_html = (
            "<p>Clips are left out of this page (<code>--no-clips</code>); each evaluation "
            "folder keeps its own in <code>clips/</code>.</p>"
        )
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>DexFruit evaluation report</title>
<style>
body {{ font-family: sans-serif; margin: 2em; max-width: 75em; }}
table {{ border-collapse: collapse; margin: 1em 0; }}
th, td {{ border: 1px solid #bbb; padding: 0.3em 0.6em; font-size: 0.9em; }}
img {{ max-width: 100%; }} figure {{ display: inline-block; margin: 0.5em; }}
</style>
<script>
// Self-check, read by headless browsers (tests/test_report.py): images that did not load
// and errors while loading end up as data attributes of the page's body.
let errors = 0;
window.addEventListener("error", () => {{ errors += 1; }}, true);
window.addEventListener("load", () => {{
  const broken = [...document.images].filter((i) => !(i.complete && i.naturalWidth > 0));
  document.body.dataset.images = document.images.length;
  document.body.dataset.brokenImages = broken.length;
  document.body.dataset.errors = errors;
}});
</script></head><body>
<h1>DexFruit evaluation report</h1>
<p>Simulated fruit, the paper's protocol (<code>dexfruit evaluate</code>): success is the
share of fresh fruit picked and placed (count, 95 % Wilson interval); stiffness kept and the
true bruised surface are measured after the regrasps of one fruit per size class and
averaged over sizes. In brackets: the paper's Table I on real fruit, whose bruise is
FruitSplat's before/after change. Best measured value per column in bold.</p>
{world}<h2>Table I</h2>
<table id="table1"><tr><th>method</th>{head}</tr>{"".join(body)}</table>
<h2>Per size class</h2>
<table id="sizes"><tr><th>method</th><th>fruit</th><th>size</th><th>fresh fruit</th>
<th>failures</th><th>regrasps</th></tr>{"".join(sizes)}</table>
<h2>Results chart</h2>{figures_html}{offsets}
<h2>Clips</h2><p>Wrist camera, both DenseTact images (top) and their change from the
untouched reference (bottom).</p>{clips_html or "<p>No evaluation filmed a clip.</p>"}
<h2>FruitSplat: one handled fruit before and after</h2>
<p>The fruit of one regrasp series, scanned on a turntable before its first grasp and after
its last, reconstructed as a 3D Gaussian splat with fruit and bruise probabilities; the
bruised share of its fruit Gaussians beside the simulator's true bruised surface.</p>
{scans}
<h2>Provenance</h2>
<table id="provenance"><tr><th>evaluation</th><th>method</th><th>source</th><th>seeds</th>
<th>processor</th><th>code</th><th>departures from the paper's protocol</th></tr>
{"".join(provenance)}</table>
</body></html>
"""


def _fruitsplat_section(scans: list[Path], out: Path) -> str:
    """Before vs after handling, per scanned fruit: the simulator's true bruised surface
    beside FruitSplat's reading of the two scans, the first frames and the comparison page
    (copied beside index.html)."""
    esc = html.escape
    if not scans:
        return "<p>No fruit was scanned.</p>"
    rows, pictures = [], []
    for folder in scans:
        summary_file = folder / "summary.json"
        if not summary_file.is_file():
            raise ValueError(f"{folder} holds no summary.json of a FruitSplat before/after run")
        s = json.loads(summary_file.read_text())
        name = folder.name
        shutil.copyfile(folder / "compare.html", out / f"fruitsplat-{name}.html")
        for label in ("before", "after"):
            shutil.copyfile(s["frames"][label], out / f"scan-{name}-{label}.png")
            pictures.append(
                f'<figure><img src="scan-{esc(name)}-{label}.png" alt="{esc(name)} {label}">'
                f"<figcaption>{esc(name)}, {label}</figcaption></figure>"
            )
        true, splat = s["true_bruise_pct"], s["fruitsplat_bruise_pct"]
        rows.append(
            f"<tr><td>{esc(name)}</td><td>{true['before']:.2f}</td><td>{true['after']:.2f}</td>"
            f"<td>{splat['before']:.2f}</td><td>{splat['after']:.2f}</td>"
            f"<td>{splat['after'] - splat['before']:+.2f}</td>"
            f"<td>{s['psnr']['before']:.1f} / {s['psnr']['after']:.1f}</td>"
            f'<td><a href="fruitsplat-{esc(name)}.html">renders</a></td></tr>'
        )
    return (
        '<table id="fruitsplat"><tr><th>fruit, method</th><th>true bruise % before</th>'
        "<th>true after</th><th>FruitSplat before</th><th>FruitSplat after</th>"
        "<th>FruitSplat change (the paper's bruise column)</th><th>held-out PSNR dB</th>"
        f"<th>splat</th></tr>{''.join(rows)}</table>{''.join(pictures)}"
    )


def build_report(
    eval_dirs: list[str | Path],
    out: str | Path,
    fruitsplat: list[str | Path] = (),
    clips: bool = True,
) -> dict:
    """Write the report folder; returns {"index": path, "rows": Table I rows}.

    ``fruitsplat``: before/after folders of `dexfruit reproduce` (summary.json and
    compare.html of FruitSplat on scans of one handled fruit), shown in their own section.
    ``clips=False`` leaves the filmed trials out (a page small enough to commit; they stay
    in each evaluation's clips/).
    """
    if not eval_dirs:
        raise ValueError("give at least one `dexfruit evaluate` folder")
    evaluations = [load_evaluation(p) for p in eval_dirs]
    _check_unique(evaluations)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    rows = table_rows(evaluations)
    figures = _figures(evaluations, out)
    offsets = _offset_section(evaluations, out)
    filmed = []
    for e in evaluations if clips else ():
        for clip in sorted((e.path / "clips").glob("*.gif")):
            name = f"clip-{e.method}-{e.fruit}-{clip.stem}.gif"
            shutil.copyfile(clip, out / name)
            filmed.append((name, f"{e.label}, {e.fruit}, {clip.stem}"))
    scans = _fruitsplat_section([Path(p) for p in fruitsplat], out)
    files = {
        "table1.md": table1_markdown(evaluations, rows),
        "table1.csv": _csv(rows),
        "index.html": _page(evaluations, rows, figures, filmed if clips else None, scans, offsets),
    }
    for name, text in files.items():
        with atomic_output(out / name) as f:
            f.write(text.encode())
    return {"index": str(out / "index.html"), "rows": rows}
