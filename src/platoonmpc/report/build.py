"""Build the reproduction report: runs → claims → figures → ``index.html`` and
``claims.json``, the whole folder written at once (:func:`write_report`).
"""

from __future__ import annotations

import os
import secrets
import shutil
import time
from pathlib import Path
from typing import Callable

import numpy as np

from ..errors import ConfigError
from ..sim.output import OutputError, check_writable_parent, write_json, write_run_folder
from . import ablations as ab
from . import claims as cl
from .figures import compare_figure, lateral_transient_figure, overshoot_figure, \
    spacing_decay_figure
from .page import fmt, kv_html, render, table_html
from .suite import QUICK_CARS, bodies_of, obtain, plan

__all__ = ["write_report", "check_report_dir", "evaluate", "REPORT_MARKER"]

REPORT_MARKER = "claims.json"
"""The file every report folder holds; only such a folder may be replaced (``--force``)."""
PAPER = ("Laganà, Wrona, De Santis: Real-Time Distributed Model Predictive Control with "
         "Gaussian Process Learning for Planar Vehicle Platooning")
MAIN = ("plf-speed-change", "plf-lane-change", "plf-emergency-braking", "acc-speed-change")


def check_report_dir(out: str | Path, force: bool = False) -> Path:
    """Validate ``--out`` before any work: missing, empty, or (with ``force``) a previous
    report's folder.

    Raises
    ------
    OutputError
        Naming ``--out`` and the problem.
    """
    out = Path(out)
    if os.path.lexists(out):
        if not out.is_dir():
            raise OutputError(f"--out {out}: exists and is not a directory")
        entries = os.listdir(out)
        if entries and not force:
            raise OutputError(f"--out {out}: folder is not empty; choose a new folder, or "
                              "--force to replace a previous report's")
        if entries and REPORT_MARKER not in entries:
            raise OutputError(f"--out {out}: not a report folder (no {REPORT_MARKER}); "
                              "--force only replaces a previous report's folder")
    return check_writable_parent(out, "--out")


def _write_folder(out: Path, fill: Callable[[Path], None], force: bool) -> None:
    """The folder ``out`` whole or not at all; a previous report is swapped out only once
    the new one is complete."""
    check_report_dir(out, force)
    if not (out.is_dir() and os.listdir(out)):
        write_run_folder(out, fill)
        return
    token = secrets.token_hex(4)
    new, old = out.with_name(f".{out.name}.new-{token}"), out.with_name(f".{out.name}.old-{token}")
    write_run_folder(new, fill)
    os.rename(out, old)
    os.rename(new, out)
    shutil.rmtree(old, ignore_errors=True)


# ---------------------------------------------------------------------- claims
def evaluate(runs: dict) -> list[cl.Claim]:
    """Every claim the runs allow: Figs. 2–5 on the runs as bundled and, where the plan
    has them, on their GP-on variants (ids ``.gp-on``); ACC vs PLF; the timing."""
    out: list[cl.Claim] = []
    for sfx, tag in (("", ""), ("-gp", ".gp-on")):
        def logs(key):
            o = runs.get(key + sfx)
            return None if o is None else o.run.logs()

        def on(claim, key):
            out.append(claim.on(key + sfx, tag))

        if (lg := logs("plf-speed-change")) is not None:
            d0 = runs["plf-speed-change" + sfx].run.config.scenario.platoon.d0_m
            twin = logs("plf-speed-change-none")
            if twin is None:
                on(cl.spacing_oscillation_decays(lg, d0), "plf-speed-change")
            else:
                pair = f"plf-speed-change{sfx} vs plf-speed-change-none{sfx}"
                out.append(cl.spacing_oscillation_decays(lg, d0, twin).on(pair, tag))
                out.append(cl.string_stable(lg, twin, d0).on(pair, tag))
        lc, none = logs("plf-lane-change"), logs("plf-lane-change-none")
        if lc is not None and none is not None:
            for fn in (cl.lane_change_onset, cl.lateral_transient_bounded,
                       cl.lateral_transient_decays):
                c = fn(lc, none)
                out.append(c.on(f"plf-lane-change{sfx} vs plf-lane-change-none{sfx}", tag))
        if (lg := logs("plf-emergency-braking")) is not None:
            cfg = runs["plf-emergency-braking" + sfx].run.config
            on(cl.gaps_above_safety_while_braking(lg, cfg.controller.limits.d_safe_m,
                                                  curvature=_curvature(cfg, lg[0]["s"])),
               "plf-emergency-braking")
        if (lg := logs("acc-speed-change")) is not None:
            cfg = runs["acc-speed-change" + sfx].run.config
            on(cl.collision_free(lg, bodies_of(cfg)), "acc-speed-change")
            on(cl.overshoot_grows_to_rear(lg), "acc-speed-change")
            if (pl := logs("plf-speed-change")) is not None:
                out.append(cl.acc_more_conservative(lg, pl).on(
                    f"acc-speed-change{sfx} vs plf-speed-change{sfx}", tag))
    main = [runs[k] for k in MAIN if k in runs]
    if main:
        keys = ", ".join(o.spec.key for o in main)
        timed = [o.run.logs() for o in main]
        out.append(cl.step_within_period(timed, main[0].run.config.controller.Ts).on(keys))
        out.extend(c.on(keys) for c in cl.qp_time_paper(timed))
    return out


def _curvature(cfg, s):
    from ..road.files import load_road

    return load_road(cfg.scenario.road).lane_reference(cfg.scenario.lane).curvature(s)


# ---------------------------------------------------------------------- figures
def _run_figures(runs: dict, fig: Path) -> None:
    """The platoon figures of ``platoonmpc run`` (no animation) for Figs. 2–5's runs."""
    from ..road.files import load_road
    from ..viz.figures import run_title
    from ..viz.platoon import platoon_figures

    for key in MAIN:
        if key in runs:
            r = runs[key].run
            cfg = r.config
            platoon_figures(r.logs(), bodies_of(cfg), load_road(cfg.scenario.road), fig / key,
                            title=run_title(cfg), d0=cfg.scenario.platoon.d0_m,
                            d_safe=cfg.controller.limits.d_safe_m, animation=False)


def _gap(logs, i):
    return np.asarray(logs[i - 1]["s"]) - np.asarray(logs[i]["s"])


def _sections(runs: dict, claims: list[cl.Claim], tables: dict, fig: Path,
              campaign) -> list:
    """(anchor, heading, figures, html) of the page, drawing the report's own figures."""
    by_id = {c.id: c for c in claims}
    rel = lambda p: p.relative_to(fig.parent).as_posix()  # noqa: E731
    sec = []

    def claims_html(prefix: str) -> str:
        items = [c for c in claims if c.id.startswith(prefix)]
        return "<ul>" + "".join(
            f"<li><a href='#claim-{c.id}'><code>{c.id}</code></a>: {fmt(c.measured)} "
            f"{'' if c.unit == '-' else c.unit} (criterion {c.threshold}) — "
            f"<b>{'pass' if c.passed else 'FAIL'}</b></li>" for c in items) + "</ul>"

    def quote(key):
        return f"<blockquote>{cl.PAPER[key]}</blockquote>"

    if "plf-speed-change" in runs:
        figs = [(f"figures/plf-speed-change/gaps.png", "our Fig. 2: CoG gaps s_(i−1) − s_i")]
        c = by_id.get("fig2-spacing-decays")
        if c is not None:
            logs = runs["plf-speed-change"].run.logs()
            d0 = runs["plf-speed-change"].run.config.scenario.platoon.d0_m
            p = spacing_decay_figure(logs, d0, c, fig / "fig2_decay.png")
            figs.append((rel(p), "the criterion: spacing-error envelope, peak, last third"))
        figs.append(("figures/plf-speed-change/speed.png", "longitudinal velocities"))
        sec.append(("fig2", "Fig. 2 — inter-vehicle distances, leader 22 → 15 m/s", figs,
                    quote("fig2") + claims_html("fig2")))
    if "plf-lane-change" in runs and "plf-lane-change-none" in runs:
        figs = [("figures/plf-lane-change/lateral_velocity.png",
                 "our Fig. 3: lateral velocities v_y (the curve's share included)")]
        p = lateral_transient_figure(runs["plf-lane-change"].run.logs(),
                                     runs["plf-lane-change-none"].run.logs(), by_id,
                                     fig / "fig3_transient.png")
        figs += [(rel(p), "the criteria: the lane change's own transient Δv_y"),
                 ("figures/plf-lane-change/topview.png", "the platoon on the road")]
        sec.append(("fig3", "Fig. 3 — lateral velocity during the lane change", figs,
                    quote("fig3-onset") + quote("fig3-transient") + claims_html("fig3")))
    if "plf-emergency-braking" in runs:
        figs = [("figures/plf-emergency-braking/speed.png", "our Fig. 4: longitudinal velocity"),
                ("figures/plf-emergency-braking/gaps.png", "our Fig. 4: CoG gaps, d_safe"),
                ("figures/plf-emergency-braking/lateral_velocity.png", "lateral velocity")]
        sec.append(("fig4", "Fig. 4 — emergency braking 30 → 6 m/s in the curve", figs,
                    quote("fig4") + claims_html("fig4")))
    if "acc-speed-change" in runs:
        figs = [("figures/acc-speed-change/speed.png", "our Fig. 5: longitudinal velocity, ACC"),
                ("figures/acc-speed-change/gaps.png", "CoG gaps under ACC")]
        c = by_id.get("acc-vs-plf-overshoot")
        if c is not None:
            groups = {"ACC": c.detail["acc_mps"], "PLF": c.detail["plf_mps"]}
            figs.append((rel(overshoot_figure(groups, fig / "fig5_overshoot.png")),
                         "speed overshoot per follower, ACC vs PLF"))
        sec.append(("fig5", "Fig. 5 — ACC fallback (radar + KF), leader 22 → 15 m/s", figs,
                    quote("fig5-collisions") + quote("fig5-overshoot")
                    + claims_html("fig5") + claims_html("acc-vs-plf")))
    sec.append(("qp", "QP and controller step time", [],
                quote("qp-time") + claims_html("realtime") + claims_html("qp-time")
                + _timing_html(runs)))
    sec += _ablation_sections(runs, tables, fig, rel)
    sec.append(_campaign_section(campaign))
    return sec


def _timing_html(runs: dict) -> str:
    rows = []
    for key in MAIN + tuple(k + "-gp" for k in MAIN):
        if key in runs:
            lg = runs[key].run.logs()
            st, qp = cl.pooled([lg], "step_ms"), cl.pooled([lg], "qp_ms")
            sv = cl.pooled([lg], "qp_solver_ms")   # finite values only
            solver = [float(sv.mean()), float(np.percentile(sv, 99))] if sv.size else \
                [float("nan")] * 2
            rows.append({"label": key, "values": [
                float(np.median(st)), float(np.percentile(st, 99)), float(st.max()),
                float(qp.mean()), float(np.percentile(qp, 99)), float(qp.max()), *solver]})
    return table_html({"title": "per run, all cars pooled (first steps left out) [ms]",
                   "columns": ["step median", "step p99", "step max", "QP call mean",
                               "QP call p99", "QP call max", "solver mean", "solver p99"],
                   "rows": rows,
                   "note": "QP: the back-end call's wall time (data in, DAQP with the "
                           "factorisation and row checks, the solution out); step: the "
                           "whole controller step; on this machine, shared with other work "
                           "(its load average is in claims.json, meta); solver: DAQP's own "
                           "reported solve time within the call (0 on a step with no solver "
                           "call)."})


def _ablation_sections(runs, tables, fig, rel) -> list:
    sec = []
    if (t := tables.get("gp")) is not None:
        panels = [(k, "gap 0–1 [m]", [(f"GP {v}", runs[k + s].run.logs()[0]["t"],
                                          _gap(runs[k + s].run.logs(), 1))
                                         for v, s in (("off", ""), ("on", "-gp"))])
                  for k in MAIN if k in runs and k + "-gp" in runs]
        p = compare_figure(panels, "GP off vs on", fig / "ablation_gp.png")
        sec.append(("ablation-gp", "Ablation: GP on vs off", [(rel(p), "first gap, GP off "
                    "vs on")], table_html(t.as_dict()) + "<p class='note'>The claims measured "
                    "with the GP on are the <code>.gp-on</code> rows of the claims table."
                    "</p>"))
    if (t := tables.get("nmpc")) is not None:
        a, b = (runs[f"speed-change-2cars-{k}"].run.logs() for k in ("rti", "nmpc"))
        panels = [("", "gap 0–1 [m]", [("RTI", a[0]["t"], _gap(a, 1)), ("NMPC", b[0]["t"], _gap(b, 1))]),
                  ("", "v_x car 1 [m/s]", [("RTI", a[1]["t"], a[1]["vx"]),
                                       ("NMPC", b[1]["t"], b[1]["vx"])])]
        p = compare_figure(panels, "RTI vs full NMPC", fig / "ablation_nmpc.png")
        diff = t.extra["difference"]
        html = table_html(t.as_dict()) + (
            f"<p>Closed loops apart by at most {fmt(diff['max_abs_vx_mps'])} m/s in v_x, "
            f"{fmt(diff['max_abs_gap_m'])} m in the gap and {fmt(1e3 * diff['max_abs_e_c_m'])}"
            f" mm in e_c; the NMPC step takes {fmt(diff['step_median_ratio'])}× the RTI "
            "step (medians).</p>")
        sec.append(("ablation-nmpc", "Ablation: RTI vs full NMPC", [(rel(p), "RTI vs NMPC")],
                    html))
    if (t := tables.get("topology")) is not None:
        names = [("PF", "plf-speed-change-pf"), ("PLF", "plf-speed-change"),
                 ("BD", "plf-speed-change-bd")]
        have = [(n, runs[k].run) for n, k in names if k in runs]
        n = have[0][1].cars
        d0 = have[0][1].config.scenario.platoon.d0_m
        panels = [(f"car {i}", f"spacing error e_{i} [m]",
                   [(nm, r.logs()[0]["t"], _gap(r.logs(), i) - d0) for nm, r in have])
                  for i in (1, n - 1)]
        p = compare_figure(panels, "spacing error of the first and last follower",
                           fig / "ablation_topology.png")
        sec.append(("ablation-topology", "Ablation: PF vs PLF vs bidirectional",
                    [(rel(p), "spacing errors per graph")], table_html(t.as_dict())))
    if (t := tables.get("acc")) is not None:
        sec.append(("ablation-acc", "Ablation: ACC vs PLF", [], table_html(t.as_dict())
                    + claims_link("acc-vs-plf-overshoot")))
    return sec


def claims_link(cid: str) -> str:
    return f"<p>Claim <a href='#claim-{cid}'><code>{cid}</code></a>.</p>"


def _campaign_section(campaign) -> tuple:
    if campaign is None:
        return ("campaign", "Campaign: minimum gap and regimes vs loss rate", [],
                "<p><b>No campaign in this report.</b> Run a campaign over the V2V loss "
                "rate (<code>platoonmpc campaign</code>, docs/campaign.md), then "
                "<code>platoonmpc report --campaign CAMPAIGN_DIR</code> with the folder "
                "holding its <code>results/</code> table.</p>")
    rows = [("source", campaign.source), ("runs", campaign.runs), ("ok", campaign.ok),
            ("failed", campaign.failed), ("collisions (ok runs)", campaign.collisions),
            ("lane violations (ok runs)", campaign.lane_violations),
            ("smallest CoG gap [m]", campaign.min_gap_m)]
    html = kv_html(rows) + (f"<p><b>{campaign.message}</b></p>" if campaign.message else "")
    caps = ["smallest CoG gap per run vs loss rate (binned), d_safe dashed",
            "share of the followers' time in each regime (mean per bin) vs loss rate"]
    return ("campaign", "Campaign: minimum gap and regimes vs loss rate",
            list(zip(campaign.figures, caps)), html)


# ---------------------------------------------------------------------- the report
def _load() -> float | None:
    """The 1-minute load average (timings on a shared machine depend on it)."""
    try:
        return float(os.getloadavg()[0])
    except OSError:
        return None


def write_report(out: str | Path, *, quick: bool = False, from_dir=None, campaign_dir=None,
                 force: bool = False, say: Callable[[str], None] = lambda line: None) -> dict:
    """Run (or read) the report's runs and write ``out``: ``index.html``,
    ``claims.json``, ``figures/`` and ``runs/`` (the runs made here). Returns the content
    of ``claims.json``.

    Raises
    ------
    OutputError, ConfigError
        Naming ``--out``, ``--from`` or ``--campaign``.
    """
    from ..records import software_versions, write_atomic
    from .campaign_plots import campaign_plots, read_results

    out = Path(out)
    check_report_dir(out, force)
    if from_dir is not None and not Path(from_dir).is_dir():
        raise ConfigError(f"--from {from_dir}: not a directory")
    if campaign_dir is not None:
        read_results(campaign_dir)  # a bad table fails before the runs
    t0 = time.perf_counter()
    load0 = _load()
    doc: dict = {}

    def fill(tmp: Path) -> None:
        runs = obtain(plan(quick), from_dir=from_dir, save_to=tmp / "runs", say=say)
        say("report: claims and figures")
        claims = evaluate(runs)
        fig = tmp / "figures"
        _run_figures(runs, fig)
        tables = {t.id: t for t in (ab.gp_table(runs), ab.nmpc_table(runs),
                                    ab.topology_table(runs), ab.acc_table(runs)) if t}
        campaign = campaign_plots(campaign_dir, fig) if campaign_dir is not None else None
        sections = _sections(runs, claims, tables, fig, campaign)
        doc.update(meta={
            "paper": PAPER, "quick": bool(quick), "quick_cars": QUICK_CARS if quick else None,
            "generated_utc": time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime()),
            "wall_s": time.perf_counter() - t0, "versions": software_versions(),
            "load_average_1min": {"start": load0, "end": _load(), "cpus": os.cpu_count()},
            "from": None if from_dir is None else str(from_dir),
            "campaign": None if campaign_dir is None else str(campaign_dir),
            "exit_code": "0 when every claim passes, 1 otherwise",
            "runs": {k: {"scenario": o.spec.scenario, "what": o.spec.what,
                         "options": o.spec.options, "source": o.source,
                         "wall_s": o.wall_s, "config_sha256": o.config_sha256}
                     for k, o in runs.items()}},
            claims=[c.as_dict() for c in claims],
            ablations=[t.as_dict() for t in tables.values()],
            campaign=None if campaign is None else campaign.as_dict())
        doc["all_passed"] = all(c.passed for c in claims)
        write_json(tmp / "claims.json", doc)
        write_atomic(tmp / "index.html", render(doc, sections).encode())

    _write_folder(out, fill, force)
    return doc
