"""A visual run report: one self-contained HTML page (figures embedded) plus the PNGs.

Figures: the peg and hole tactile images; the reconstructed height maps and the filtered
2-D clouds with the registration overlay (peg red, hole blue, as in the paper's Fig. 6),
both re-computed from the logged frames with the logged estimator; the insertion wrench
trace against the force limit; the state timeline.
"""

from __future__ import annotations

import base64
import html
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from cell.audit import audit_log  # noqa: E402
from cell.logread import read_log  # noqa: E402
from cell.replay import logged_frames  # noqa: E402

STATE_COLOURS = {"safe": "#d62728", "aborted": "#7f0000", "done": "#2ca02c"}


def _save(fig, path: Path) -> Path:
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return path


def _tactile(frames, out: Path) -> Path | None:
    if "peg" not in frames or "hole" not in frames:
        return None
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.4))
    for ax, kind in zip(axes, ("peg", "hole"), strict=True):
        f = frames[kind]
        h, w = f.image.shape[:2]
        ext = [
            -(w - 1) / 2 * f.mm_per_pixel,
            (w - 1) / 2 * f.mm_per_pixel,
            (h - 1) / 2 * f.mm_per_pixel,
            -(h - 1) / 2 * f.mm_per_pixel,
        ]
        ax.imshow(f.image, extent=ext)
        ax.set_title(f"{kind} touch ({f.mm_per_pixel:.4f} mm/px)")
        ax.set_xlabel("x (mm)")
        ax.set_ylabel("y (mm)")
    return _save(fig, out / "tactile.png")


def _estimate_figures(frames, log, out: Path) -> tuple[list[Path], str]:
    """Height maps and registration overlay from a replay with the logged estimator."""
    from cell import registry
    from cell.contracts import PluginContext
    from cell.recipe import CellConfig, ConnectorRecipe, from_text

    try:
        recipe = from_text(log.attachments["recipe.yaml"], "recipe.yaml", ConnectorRecipe)
        cell = from_text(log.attachments["cell.yaml"], "cell.yaml", CellConfig)
        est_cls = registry.load("estimator", cell.estimator.plugin)
        est = est_cls(dict(cell.estimator.params), PluginContext(recipe, 0, None)).estimate(
            frames["peg"], frames["hole"], frames.get("background")
        )
    except Exception as exc:  # a report must still be written for a log that cannot replay
        return [], f"estimate not re-computed: {exc}"
    paths = []
    if est.peg_height_mm is not None and est.hole_height_mm is not None:
        fig, axes = plt.subplots(1, 2, figsize=(9, 3.4))
        for ax, (name, hm) in zip(
            axes, (("peg", est.peg_height_mm), ("hole", est.hole_height_mm)), strict=True
        ):
            im = ax.imshow(hm, cmap="viridis")
            ax.set_title(f"reconstructed {name} height (mm)")
            fig.colorbar(im, ax=ax, shrink=0.8)
        paths.append(_save(fig, out / "height_maps.png"))
    if len(est.peg_points_mm) and len(est.hole_points_mm):
        fig, ax = plt.subplots(figsize=(6, 4.5))
        moved = est.T_sp_sh.apply(est.peg_points_mm)
        ax.scatter(
            est.hole_points_mm[:, 0], est.hole_points_mm[:, 1], s=3, c="tab:blue", label="hole"
        )
        ax.scatter(moved[:, 0], moved[:, 1], s=3, c="tab:red", alpha=0.6, label="peg (registered)")
        ax.set_aspect("equal")
        ax.invert_yaxis()
        ax.set_xlabel("x (mm)")
        ax.set_ylabel("y (mm)")
        t = est.T_sp_sh
        ax.set_title(
            f"registration: {t.x_mm:.3f}, {t.y_mm:.3f} mm, {t.theta_deg:.2f}°, "
            f"inliers {est.inlier_ratio:.2f}"
        )
        ax.legend(loc="upper right")
        paths.append(_save(fig, out / "registration.png"))
    return paths, ""


def _wrench(log, limit, out: Path) -> Path | None:
    w = [m.json() for m in log.topic("/robot/wrench")]
    if not w:
        return None
    t = np.array([x["stamp_s"] for x in w])
    fig, ax = plt.subplots(figsize=(8, 3))
    for key, colour in (("fz", "tab:red"), ("fx", "tab:blue"), ("fy", "tab:green")):
        ax.plot(t, [x[key] for x in w], color=colour, label=key.upper())
    if limit is not None:
        ax.axhline(limit, color="k", ls="--", label=f"force limit {limit:.1f} N")
    ax.set_xlabel("cycle time (s)")
    ax.set_ylabel("force (N)")
    ax.legend(loc="upper left")
    ax.set_title("insertion wrench")
    return _save(fig, out / "wrench.png")


def _timeline(a, out: Path) -> Path | None:
    if not a.states:
        return None
    fig, ax = plt.subplots(figsize=(8, 0.45 * len(a.states) + 1))
    for i, s in enumerate(a.states):
        ax.barh(
            i,
            max(s.duration_s or 0.0, 0.02),
            left=s.entered_s,
            color=STATE_COLOURS.get(s.state, "tab:gray"),
        )
    ax.set_yticks(range(len(a.states)), [s.state for s in a.states])
    ax.invert_yaxis()
    ax.set_xlabel("cycle time (s)")
    ax.set_title(f"states — {a.outcome}")
    return _save(fig, out / "timeline.png")


def write_report(path: str | Path, out_dir: str | Path) -> Path:
    """Write ``report.html`` and its PNGs into ``out_dir``; returns the HTML path."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    a = audit_log(path)
    log = read_log(path)
    frames = logged_frames(log)
    figures = [_tactile(frames, out)]
    est_figs, est_note = (
        _estimate_figures(frames, log, out)
        if "peg" in frames and "hole" in frames
        else ([], "no tactile frames in the log")
    )
    figures += est_figs
    figures += [_wrench(log, a.force_limit_n, out), _timeline(a, out)]
    figures = [f for f in figures if f is not None]

    def row(s) -> str:
        dur = "" if s.duration_s is None else f"{s.duration_s:.2f}"
        return (
            f"<tr><td>{html.escape(s.state)}</td><td>{s.entered_s:.2f}</td><td>{dur}</td>"
            f"<td>{html.escape(s.trigger)}</td></tr>"
        )

    rows = "".join(row(s) for s in a.states)
    imgs = "".join(
        f'<figure><img alt="{f.stem}" src="data:image/png;base64,'
        f'{base64.b64encode(f.read_bytes()).decode()}"><figcaption>{f.stem}</figcaption></figure>'
        for f in figures
    )
    colour = {"success": "#2ca02c", "failed": "#d62728"}.get(a.outcome, "#ff7f0e")
    page = f"""<!doctype html>
<html><head><meta charset="utf-8"><title>run report {html.escape(a.run_id)}</title>
<style>body{{font-family:sans-serif;margin:2em;max-width:1100px}}
.outcome{{color:{colour};font-weight:bold}} td,th{{padding:2px 10px;text-align:left}}
figure{{display:inline-block;margin:1em 1em 0 0}} img{{max-width:100%}}</style></head>
<body><h1>{html.escape(a.run_id)}</h1>
<p>recipe <b>{html.escape(a.recipe)}</b>, seed {html.escape(a.seed)} —
<span class="outcome">{a.outcome.upper()}</span>{"" if a.complete else " (interrupted log)"}</p>
<p><b>cause:</b> {html.escape(a.cause)}</p>
{f"<p><i>{html.escape(est_note)}</i></p>" if est_note else ""}
<table><tr><th>state</th><th>entered (s)</th><th>duration (s)</th><th>via</th></tr>{rows}</table>
{imgs}
<script>window.addEventListener("load",function(){{var i=document.images,n=0;
for(var k=0;k<i.length;k++){{if(i[k].complete&&i[k].naturalWidth>0)n++;}}
document.body.setAttribute("data-figures-loaded",n+"/"+i.length);}});</script>
</body></html>
"""
    html_path = out / "report.html"
    html_path.write_text(page, encoding="utf-8")
    return html_path
