"""A visual run report: one self-contained HTML page (figures embedded) plus the PNGs.

Figures, each with a caption saying what it shows: the peg and hole tactile images, with the
estimated hole outline (and, in simulation, the true one) drawn on the hole image; the
reconstructed height maps and the filtered 2-D clouds with the registration overlay (peg red,
hole blue, as in the paper's Fig. 6), both re-computed from the logged frames with the logged
estimator; the insertion force against time and against depth, with the recipe's insertion
force and force limit drawn in; the state timeline. The page also gives the software version,
the recipe hash, the estimate's error against the simulator's truth where there is one, and
the logged recipe's differences from the shipped recipe of the same name.
"""

from __future__ import annotations

import base64
import html
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from cell.logs import topics
from cell.logs.audit import audit_log, logged_recipe  # noqa: E402
from cell.logs.read import read_log  # noqa: E402
from cell.logs.replay import logged_frames  # noqa: E402
from cell.plotlegend import legend_below  # noqa: E402

STATE_COLOURS = {"safe": "#d62728", "aborted": "#7f0000", "done": "#2ca02c"}


def _save(fig, path: Path) -> Path:
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return path


def _outline_in_hole_image(log, recipe, key: str, source: str) -> np.ndarray | None:
    """The peg outline's vertices (mm) placed in the hole touch's sensor frame by the logged
    ``key`` transform of topic ``source`` (the estimate, or the simulator's truth)."""
    from cell.geometry import SE2, boundary_vertices

    frames_msgs, msgs = log.topic(topics.FRAMES), log.topic(source)
    if recipe is None or not frames_msgs or not msgs:
        return None
    T_sp_p = SE2(**frames_msgs[-1].json()["T_sp_p"])
    T_sp_sh = SE2(**msgs[-1].json()[key])
    return T_sp_sh.apply(T_sp_p.apply(boundary_vertices(recipe.peg.outline_polygon())))


def _tactile(frames, log, recipe, out: Path) -> Path | None:
    if "peg" not in frames or "hole" not in frames:
        return None
    overlays = {
        "estimate": _outline_in_hole_image(log, recipe, "T_sp_sh", topics.ESTIMATE),
        "SIMULATION TRUTH": _outline_in_hole_image(log, recipe, "T_sp_sh_true", topics.SIM_TRUTH),
    }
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
        if kind == "hole":
            for (label, pts), style in zip(overlays.items(), ("-", "--"), strict=True):
                if pts is not None:
                    colour = "yellow" if label == "estimate" else "cyan"
                    ax.plot(pts[:, 0], pts[:, 1], style, color=colour, lw=1.2, label=label)
                    ax.set_xlim(ext[0], ext[1])
                    ax.set_ylim(ext[2], ext[3])
            if any(p is not None for p in overlays.values()):
                legend_below(ax, fontsize=8)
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
        moved = est.placed_peg_points_mm()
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
        legend_below(ax, fontsize=8)
        paths.append(_save(fig, out / "registration.png"))
    return paths, ""


def _force_lines(ax, a) -> None:
    """The recipe's insertion force and force limit as horizontal lines on a force axis."""
    if a.insertion_force_n is not None:
        ax.axhline(a.insertion_force_n, color="tab:orange", ls=":",
                   label=f"insertion force {a.insertion_force_n:.1f} N")  # fmt: skip
    if a.force_limit_n is not None:
        ax.axhline(
            a.force_limit_n, color="k", ls="--", label=f"force limit {a.force_limit_n:.1f} N"
        )


def _wrench(log, a, out: Path) -> list[Path]:
    """Force against time, and Fz against the measured (and commanded) insertion depth."""
    w = [m.json() for m in log.topic(topics.WRENCH)]
    if not w:
        return []
    t = np.array([x["stamp_s"] for x in w])
    fig, ax = plt.subplots(figsize=(8, 3))
    for key, colour in (("fz", "tab:red"), ("fx", "tab:blue"), ("fy", "tab:green")):
        ax.plot(t, [x[key] for x in w], color=colour, label=key.upper())
    _force_lines(ax, a)
    ax.set_xlabel("cycle time (s)")
    ax.set_ylabel("force (N)")
    legend_below(ax, fontsize=8)
    ax.set_title("insertion wrench against time")
    paths = [_save(fig, out / "wrench.png")]
    with_depth = [x for x in w if x.get("depth_mm") is not None]
    if with_depth:
        fig, ax = plt.subplots(figsize=(8, 3))
        fz = [x["fz"] for x in with_depth]
        ax.plot([x["depth_mm"] for x in with_depth], fz, color="tab:red", marker=".", ms=3,
                label="Fz, measured depth")  # fmt: skip
        cmd = [x.get("depth_cmd_mm") for x in with_depth]
        if all(c is not None for c in cmd) and cmd != [x["depth_mm"] for x in with_depth]:
            ax.plot(cmd, fz, color="tab:purple", ls="--", lw=1, label="Fz, commanded depth")
        _force_lines(ax, a)
        ax.set_xlabel("peg tip depth below the hole face (mm)")
        ax.set_ylabel("Fz (N)")
        legend_below(ax, fontsize=8)
        ax.set_title("insertion force against depth")
        paths.append(_save(fig, out / "force_depth.png"))
    return paths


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
    ax.set_xlabel(f"cycle time ({a.clock} s)" if a.clock != "?" else "cycle time (s)")
    ax.set_title(f"states — {a.outcome}")
    return _save(fig, out / "timeline.png")


CAPTIONS = {
    "tactile": "The peg and hole touches as the sensor saw them (mm in the sensor frame). On the "
    "hole image: the hole outline where the estimate puts it (yellow) and, in simulation, where "
    "it truly is (cyan, dashed).",
    "height_maps": "Gel heights reconstructed from the two touches by the logged estimator "
    "(re-computed from the logged frames).",
    "registration": "Filtered cross-sections: hole (blue) and peg moved by the estimate (red); "
    "a good estimate lays the red points on the blue ones.",
    "wrench": "Wrist force during the cycle against time, with the recipe's insertion force "
    "and force limit.",
    "force_depth": "Insertion force against the peg tip's depth below the hole face: a rise "
    "before the full depth is where the peg stopped (chamfer, feature, jam).",
    "timeline": "The cycle's states against time (on the clock the log names: simulated time "
    "in the simulated cell, wall-clock time on a real one).",
}


def _recipe_diff(log, name: str) -> str:
    """The logged recipe's unified diff against the shipped recipe of the same name ("" when
    none ships under that name or they are the same)."""
    import difflib

    from cell.errors import RecipeError
    from cell.locate import shipped

    logged = log.attachments.get("recipe.yaml")
    try:
        path = shipped(name, "connectors")
    except RecipeError:
        return ""
    if logged is None:
        return ""
    lines = difflib.unified_diff(
        path.read_text(encoding="utf-8").splitlines(),
        logged.decode("utf-8", "replace").splitlines(),
        f"shipped {name}.yaml", "logged recipe.yaml", lineterm="",
    )  # fmt: skip
    return "\n".join(lines)


def _facts(a) -> str:
    """Version, recipe hash and (in simulation) the estimate's error, as an HTML list."""
    items = [f"software {html.escape(a.software)}", f"recipe hash <code>{a.recipe_hash}</code>"]
    if a.estimate_error is not None:
        e = a.estimate_error
        items.append(
            f"estimate error against the SIMULATION TRUTH: {e['trans_mm']:.3f} mm, "
            f"{e['rot_deg']:.2f}° (modulo the part's symmetry, {html.escape(a.symmetry or '?')})"
        )
    return "<ul>" + "".join(f"<li>{i}</li>" for i in items) + "</ul>"


def _state_row(s) -> str:
    """One state of the timeline as a table row (times in simulated s)."""
    dur = "" if s.duration_s is None else f"{s.duration_s:.2f}"
    return (
        f"<tr><td>{html.escape(s.state)}</td><td>{s.entered_s:.2f}</td><td>{dur}</td>"
        f"<td>{html.escape(s.trigger)}</td></tr>"
    )


def _figure_html(f: Path) -> str:
    """A PNG embedded as a captioned figure (the page is one self-contained file)."""
    caption = html.escape(CAPTIONS.get(f.stem, f.stem))
    data = base64.b64encode(f.read_bytes()).decode()
    return (
        f'<figure data-figure="{f.stem}"><img alt="{caption}" '
        f'src="data:image/png;base64,{data}"><figcaption>{caption}</figcaption></figure>'
    )


def _diff_html(diff: str, recipe: str) -> str:
    """The logged recipe's diff against the shipped one of its name, or a line saying none."""
    if not diff:
        return "<p>recipe: the same as the shipped one of that name, or none ships.</p>"
    return (
        f"<h2>recipe against the shipped {html.escape(recipe)}.yaml</h2>"
        f'<pre class="diff">{html.escape(diff)}</pre>'
    )


def write_report(path: str | Path, out_dir: str | Path) -> Path:
    """Write ``report.html`` and its PNGs into ``out_dir``; returns the HTML path."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    a = audit_log(path)
    log = read_log(path)
    recipe = logged_recipe(log)
    frames = logged_frames(log)
    figures = [_tactile(frames, log, recipe, out)]
    est_figs, est_note = (
        _estimate_figures(frames, log, out)
        if "peg" in frames and "hole" in frames
        else ([], "no tactile frames in the log")
    )
    figures += est_figs
    figures += [*_wrench(log, a, out), _timeline(a, out)]
    figures = [f for f in figures if f is not None]

    rows = "".join(_state_row(s) for s in a.states)
    imgs = "".join(_figure_html(f) for f in figures)
    diff_html = _diff_html(_recipe_diff(log, a.recipe), a.recipe)
    colour = {"success": "#2ca02c", "failed": "#d62728"}.get(a.outcome, "#ff7f0e")
    page = f"""<!doctype html>
<html><head><meta charset="utf-8"><title>run report {html.escape(a.run_id)}</title>
<style>body{{font-family:sans-serif;margin:2em;max-width:1100px}}
.outcome{{color:{colour};font-weight:bold}} td,th{{padding:2px 10px;text-align:left}}
figure{{display:inline-block;margin:1em 1em 0 0;max-width:48%;vertical-align:top}}
img{{max-width:100%}} figcaption{{font-size:90%;color:#333}}
pre.diff{{background:#f6f6f6;padding:0.5em;overflow-x:auto}}</style></head>
<body><h1>{html.escape(a.run_id)}</h1>
<p>recipe <b>{html.escape(a.recipe)}</b>, seed {"?" if a.seed is None else a.seed} —
<span class="outcome">{a.outcome.upper()}</span>{"" if a.complete else " (interrupted log)"}</p>
<p><b>cause:</b> {html.escape(a.cause)}</p>
{_facts(a)}
{f"<p><i>{html.escape(est_note)}</i></p>" if est_note else ""}
<table><tr><th>state</th><th>entered (s)</th><th>duration (s)</th><th>via</th></tr>{rows}</table>
{imgs}
{diff_html}
<script>window.addEventListener("load",function(){{var i=document.images,n=0;
for(var k=0;k<i.length;k++){{if(i[k].complete&&i[k].naturalWidth>0)n++;}}
document.body.setAttribute("data-figures-loaded",n+"/"+i.length);}});</script>
</body></html>
"""
    html_path = out / "report.html"
    html_path.write_text(page, encoding="utf-8")
    return html_path
