"""The report: :class:`Report` (the result of :func:`fatigue_sim.reproduce.run`), its markdown
and JSON, and the publication of ``report.md``, ``report.json``, ``figures/`` and ``tables/``.

Publication is ordered so that nothing partial looks complete: everything is written into a
staging folder first; then the old ``report.md`` and ``report.json`` are removed, the figure and
table folders swapped in by renames, and ``report.json`` and last ``report.md`` renamed into
place. A run killed at any point leaves either the previous complete report or no ``report.md``.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import shutil
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .._storage import json_bytes, write_atomic
from ..machine import library_line
from .analysis import AnalysisResult
from .spec import ReproduceSpec

__all__ = ["Report", "claims_text", "publish", "render_markdown", "report_dict"]

FORMAT = "fatigue_sim.reproduce.report"
VERDICT_MARK = {"confirmed": "confirmed", "missed": "**missed**", "spurious": "**spurious**",
                "absent": "absent", "not confirmed": "not confirmed",
                "not testable": "not testable"}


@dataclass
class Report:
    """The outcome of a reproduction.

    Attributes
    ----------
    path : Path
        The output directory.
    spec : ReproduceSpec
    tables : dict of pandas.DataFrame
        ``claims``, ``claim_tests``, ``parameters``, ``identification_error``, ``convergence``,
        ``c1_versus_baselines``, ``track``, ``variance_split``, ``variance_growth``,
        ``classification``, ``timings``, ``timings_identification``, ``failures`` (also written
        as ``tables/NAME.csv``; the ``timings*`` tables are wall times, kept out of
        ``report.json``'s results).
    figures : dict of Path
        ``fig3``, ``fig4``, ``fig5``, ``fig6a``, ``fig6b``.
    verdicts : dict
        Pipeline key → claim or sub-claim id → verdict.
    timings : dict
        Wall time per stage [s] (the only numbers that vary between identical runs).
    failures : dict
        Pipeline key → count, episode ids and messages of the failed identifications.
    """

    path: Path
    spec: ReproduceSpec
    tables: dict[str, Any]
    figures: dict[str, Path]
    verdicts: dict[str, dict[str, str]]
    timings: dict[str, float]
    failures: dict[str, Any]
    command: str = ""
    results: dict[str, Any] = field(default_factory=dict)

    @property
    def claims(self) -> Any:
        """The claims table (DataFrame)."""
        return self.tables["claims"]

    def claims_table(self) -> str:
        """The claims table as printable text."""
        return claims_text(self.tables["claims"], self.spec)

    @property
    def n_failed(self) -> int:
        return int(sum(f["count"] for f in self.failures.values()))

    def __str__(self) -> str:
        lines = [f"{self.path}/report.md: reproduction {self.spec.name!r}"
                 + (" (null campaign)" if self.spec.null else ""), self.claims_table()]
        if self.n_failed:
            lines.append(f"{self.n_failed} identification(s) failed (listed in the report; "
                         f"re-run the same command to retry them)")
        return "\n".join(lines)


# --------------------------------------------------------------------------------------------
# formatting helpers
# --------------------------------------------------------------------------------------------
def _f(v: Any, digits: int = 3) -> str:
    if v is None:
        return "-"
    if isinstance(v, float | np.floating):
        if not math.isfinite(v):
            return "-"
        if abs(v) >= 1000:
            return f"{v:,.0f}"
        return f"{v:.{digits}g}"
    return str(v)


def _ms(v: float, digits: int = 0) -> str:
    return "-" if v is None or not math.isfinite(v) else f"{1000 * v:.{digits}f}"


def _pct(v: float) -> str:
    return "-" if v is None or not math.isfinite(v) else f"{100 * v:.0f} %"


def _p(p: float) -> str:
    if p is None or not math.isfinite(p):
        return "-"
    return f"{p:.2g}" if p >= 1e-3 else f"{p:.1e}"


def md_table(header: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    out = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for r in rows:
        out.append("| " + " | ".join(str(x).replace("|", "/") for x in r) + " |")
    return "\n".join(out)


def claims_text(claims: Any, spec: ReproduceSpec) -> str:
    """Fixed-width claims table for the terminal."""
    pipes = [p for p in spec.pipelines if f"{p.key}_verdict" in claims.columns]
    head = f"{'claim':<10}{'truth':<13}" + "".join(f"{p.label:<26}" for p in pipes)
    lines = [head, "-" * len(head)]
    for _, r in claims.iterrows():
        t = str(r["truth"]).split(" (")[0]
        t = "n/a" if t.startswith("n/a") else t
        cells = []
        for p in pipes:
            rate = r.get(f"{p.key}_rate")
            rt = f" {100 * rate:.0f}%" if rate is not None and math.isfinite(rate) else ""
            cells.append(f"{r[f'{p.key}_verdict']}{rt}")
        ind = "" if r["level"] == "claim" else "  "
        lines.append(f"{ind + r['id']:<10}{t:<13}" + "".join(f"{c:<26}" for c in cells))
    lines.append("verdicts: confirmed / missed / spurious / absent (truth vs identified); "
                 "% = bootstrap replication rate")
    return "\n".join(lines)


# --------------------------------------------------------------------------------------------
# markdown
# --------------------------------------------------------------------------------------------
def render_markdown(spec: ReproduceSpec, res: AnalysisResult, info: Mapping[str, Any]) -> str:
    """The report (figures linked relatively: ``figures/NAME.png``)."""
    an = spec.analysis
    camp = info["campaign"]
    pipes = [p for p in spec.pipelines if p.key in res.verdicts]
    prim = spec.primary
    L: list[str] = []
    title = "Reproduction of Zhao (2015)" + (" — null campaign" if spec.null else "")
    L += [f"# {title}: `{spec.name}` scale", ""]
    L += [f"Command: `{info['command']}`  ", f"fatigue_sim {info['version']}; campaign "
          f"`{camp.name}`: {camp.n_episodes:,} episodes ({len(camp.profiles)} profiles × "
          f"{len(camp.levels)} levels × {len(camp.vehicles)} cars × {len(camp.road_kinds)} road "
          f"kinds × {camp.repetitions} repetitions, {camp.duration:g} s at {1 / camp.dt:g} Hz); "
          f"plant: {info['vehicle_model']}; wall time {info['wall']:.0f} s "
          f"({info['resumed']}).", ""]
    L += ["**What this answers.** The paper identifies (T_p, T_h, t_d) of drivers at three "
          "fatigue levels with RCQGA and draws conclusions from the clouds of identified "
          "parameters (its Fig. 6). Here the drivers are synthetic with a known truth law "
          "(DESIGN.md §3.4), so each conclusion is tested twice — on the true parameters "
          "(does it hold in the world that made the data?) and on the identified ones (does "
          "the paper's method find it?) — and the verdict says whether the method confirms, "
          "misses or invents it.", ""]
    if spec.null:
        L += ["**Null campaign.** The truth law here does not depend on the fatigue level: "
              f"every level draws its margin, T_h and t_d from the `{spec.null_reference}` "
              "level's distribution and keeps only its own steering disturbance "
              "(`fatigue_sim.reproduce.null_fatigue_model`). Whatever the identified "
              "parameters find about levels below comes from the method alone; the "
              "replication rates say how often a repetition of the experiment would find it.",
              ""]
    if spec.notes:
        L += ["**Departures at this scale.**", ""] + [f"- {n}" for n in spec.notes] + [""]
    nf = sum(f["count"] for f in res.failures.values())
    if nf:
        L += [f"**{nf} identification(s) failed** and are excluded from the statistics (listed "
              "under *Failed identifications*; re-running the same command retries them).", ""]

    # ---- claims ----
    L += ["## The paper's conclusions, tested", ""]
    head = ["", "statement", "truth"]
    for p in pipes:
        head += [f"{p.label}", "verdict"]
    rows = []
    for _, r in res.claims.iterrows():
        name = f"**{r['id']}**" if r["level"] == "claim" else r["id"]
        truth = r["truth"] + (f"; rep. {_pct(r['truth_rate'])}"
                              if math.isfinite(r["truth_rate"]) else "")
        cells = [name, r["statement"], truth]
        for p in pipes:
            rate = r[f"{p.key}_rate"]
            cells += [r[p.key] + (f"; rep. {_pct(rate)}" if math.isfinite(rate) else ""),
                      VERDICT_MARK.get(r[f"{p.key}_verdict"], r[f"{p.key}_verdict"])]
        rows.append(cells)
    L += [md_table(head, rows), ""]
    L += [f"*Decision rule.* Each source (truth, each pipeline) is one family of tests, Holm-"
          f"corrected at α = {an.alpha:g} (parameter claims: 12 tests; method claims: C1a, C1b "
          f"and C2 of every pipeline). Means: Welch's t test; spreads: Brown–Forsythe "
          f"(absolute deviations from each profile × car cell's median, one-sided); \"do not "
          f"differ\" (C5a): equivalence — a TOST showing the ratio of spreads inside "
          f"[1/{an.equivalence_ratio:g}, {an.equivalence_ratio:g}]; a non-significant "
          f"difference alone would be absence of evidence. A sub-claim is *found* when all its "
          f"tests are significant, a claim when all its sub-claims are. Verdict: *confirmed* "
          f"(found in truth and from the identified), *missed* (true, not found), *spurious* "
          f"(found, not true), *absent* (neither). \"rep.\" is the share of "
          f"{an.n_boot} stratified bootstrap replicates in which it is found (an estimate of "
          f"how often a repetition of this experiment would find it). C1's target: within "
          f"{spec.convergence.target:g} (relative) of the best J found on the record (a pair "
          f"where neither run reaches it goes to the lower J at the budget); C2's "
          f"tolerance: {100 * an.track_tolerance:.0f} % of the {an.lane_half_width:g}-m lane "
          f"half-width. Every test, with its effect size, CI, p, Holm p and minimal detectable "
          f"effect at {100 * an.power:.0f} % power, is in *Elementary tests* below and "
          f"`tables/claim_tests.csv`.", ""]

    # ---- figures ----
    fig = res.figures
    if "fig3" in fig:
        L += ["## Fig. 3 — convergence (claim C1)", "", "![Fig. 3](figures/fig3.png)", ""]
        ct = res.tables["convergence"]
        L += [md_table(["method", "runs", "reached target", "median evaluations to target",
                        "median final (J − J*)/J*", "median evaluations used"],
                       [[r.method, r.runs, _pct(r.reached), _f(r.median_evals_to_target),
                         _f(r.median_final_excess, 2), _f(r.median_evals)]
                        for r in ct.itertuples()]), ""]
        d = res.tables.get("c1_versus_baselines")
        if d is not None and len(d):
            L += ["Where RCQGA stands (exact two-sided sign tests over record × seed pairs, not "
                  "part of the claims family):", ""]
            L += [md_table(["RCQGA versus", "RCQGA faster", "slower", "ties",
                            "share faster [95 % CI]", "p"],
                           [[r.versus, r.rcqga_faster, r.rcqga_slower, r.ties,
                             f"{_pct(r.share_rcqga_faster)} [{_pct(r.ci_low)}, "
                             f"{_pct(r.ci_high)}]", _p(r.p_two_sided)]
                            for r in d.itertuples()]), ""]
    L += ["## Fig. 4 — the test roads", "", "![Fig. 4](figures/fig4.png)", ""]
    if "fig5" in fig:
        f5 = res.fig5
        L += ["## Fig. 5 — recorded track vs closed-loop replay (claim C2)", "",
              "![Fig. 5](figures/fig5.png)", "",
              f"Episode {f5['episode_id']} is the large-curvature episode with the median RMS "
              f"track difference of {prim.label} (a typical case). Identified "
              f"(T_p, T_h, t_d) = ({f5['identified']['Tp']:.3f}, {f5['identified']['Th']:.3f}, "
              f"{f5['identified']['td']:.3f}) s, true ({f5['true']['Tp']:.3f}, "
              f"{f5['true']['Th']:.3f}, {f5['true']['td']:.3f}) s. The replays are noise-free "
              "(the paper's theoretical trajectory); the replay with the true parameters shows "
              "how much of the difference the disturbance alone makes.", ""]
        tt = res.tables["track"]
        L += [md_table(["parameters", "episodes", "mean RMS [cm]", "median", "95th pct",
                        "max", "mean / half-width", "diverged"],
                       [[r.label, r.n, f"{100 * r.mean_rms_m:.1f}", f"{100 * r.median_rms_m:.1f}",
                         f"{100 * r.p95_rms_m:.1f}", f"{100 * r.max_rms_m:.1f}",
                         _pct(r.mean_rms_over_half_width), r.diverged]
                        for r in tt.itertuples()]), ""]
    for tag, kind in (("a", "gentle"), ("b", "large_curvature")):
        if f"fig6{tag}" in fig:
            L += [f"## Fig. 6{tag} — parameter clouds, {kind.replace('_', '-')} roads", "",
                  f"![Fig. 6{tag}](figures/fig6{tag}.png)", ""]
    L += _parameter_md(res, spec, pipes)

    # ---- spread analysis ----
    L += ["## Spread analysis: drivers or estimation?", "",
          "Within each profile × car cell, var(identified) = var(true) + var(error) + "
          "2 cov(true, error) exactly; bootstrap 95 % CIs in brackets (ms²). The growth from "
          f"`{camp.levels[0]}` to `{camp.levels[-1]}`:", ""]
    L += [f"- {s}" for s in res.spread_answer] + [""]
    vs = res.tables.get("variance_split")
    if vs is not None and len(vs):
        rows = []
        for r in vs.itertuples():
            rows.append([next((p.label for p in pipes if p.key == r.pipeline), r.pipeline),
                         r.road_kind, r.level, r.param, r.n,
                         _ms(math.sqrt(max(r.var_identified, 0)), 1),
                         _ms(math.sqrt(max(r.var_true, 0)), 1),
                         _ms(math.sqrt(max(r.var_error, 0)), 1),
                         f"{1e6 * r.two_cov:+.0f}", _pct(r.share_var_error)])
        L += [md_table(["pipeline", "road", "level", "param", "n", "sd identified [ms]",
                        "sd true", "sd error", "2 cov [ms²]", "error share of var"], rows), ""]

    # ---- classification ----
    L += ["## Fatigue-level classification", "",
          "Nested cross-validated accuracy (the model — LDA, QDA or logistic regression — "
          f"chosen by an inner {an.cv_folds}-fold search in each outer fold; Wilson 95 % CI) "
          "of the level from the stability margin T_p / T_p,min(T_h, t_d, u_max, car), T_h, "
          "t_d, the road kind and the profile, against the Bayes-optimal accuracy of the "
          "generating law given (T_p, T_h, t_d) and the episode's profile, car, road kind and "
          "top speed (Monte Carlo over the exact class densities, ± 1.96 MC standard errors). "
          f"Chance is {100 / len(camp.levels):.0f} %.", ""]
    ctab = res.tables["classification"]
    L += [md_table(["parameters", "features", "n", "accuracy [95 % CI]", "models chosen"],
                   [[r.label, r.features, r.n, f"{_pct(r.accuracy)} [{_pct(r.ci_low)}, "
                     f"{_pct(r.ci_high)}]", r.models] for r in ctab.itertuples()]), ""]

    # ---- identification error ----
    L += ["## Identification error", ""]
    et = res.tables["identification_error"]
    secs = res.tables.get("timings_identification")
    sec = ({(r.pipeline, r.road_kind): r.median_seconds for r in secs.itertuples()}
           if secs is not None and len(secs) else {})
    rows = []
    for r in et.itertuples():
        d = r._asdict()
        rows.append([next((p.label for p in pipes if p.key == r.pipeline), r.pipeline),
                     r.road_kind, r.n, r.failed]
                    + [f"{d[f'bias_{q}_ms']:+.0f} / {d[f'sd_{q}_ms']:.0f} / "
                       f"{d[f'rmse_{q}_ms']:.0f}" for q in PARAM_KEYS]
                    + [" / ".join(_pct(d[f"coverage_{q}"]) for q in PARAM_KEYS)
                       + (f" ({r.intervals})" if r.intervals != "none" else ""),
                       _f(r.median_evals), _pct(r.cost_le_truth),
                       _f(sec.get((r.pipeline, r.road_kind), float("nan")))])
    L += [md_table(["pipeline", "road", "n", "failed", "T_p bias / sd / RMSE [ms]", "T_h",
                    "t_d", "95 % coverage T_p / T_h / t_d", "median evaluations",
                    "cost ≤ cost at truth", "median s/record"], rows), ""]
    L += ["\"cost ≤ cost at truth\": the share of records where the search found a point at "
          "least as good as the true parameters (search success; the rest is estimation "
          "error). Seconds per record: wall time of the identify call (intervals included) on "
          "this run's host, the only column that varies between identical runs.", ""]

    # ---- failures ----
    if nf:
        L += ["## Failed identifications", ""]
        for key, f in res.failures.items():
            if f["count"]:
                first = f["errors"][0] if f["errors"] else ""
                L += [f"- {key}: {f['count']} episode(s) {f['episodes'][:20]}"
                      f"{' ...' if f['count'] > 20 else ''}; first error: `{first[:200]}`"]
        L += [""]

    # ---- elementary tests ----
    L += ["## Elementary tests", ""]
    tt = res.tables["claim_tests"]
    rows = []
    for r in tt.itertuples():
        src = "method" if r.source == "method" else (
            "truth" if r.source == "true" else next((p.label for p in pipes
                                                     if p.key == r.source), r.source))
        est = r.estimate
        if r.kind == "mean":
            e = f"{_ms(est, 1)} ms [{_ms(r.ci_low, 1)}, {_ms(r.ci_high, 1)}]"
            mde = f"{_ms(r.mde, 1)} ms"
        elif r.kind in ("spread", "equivalence"):
            e = f"×{_f(est)} [{_f(r.ci_low)}, {_f(r.ci_high)}]"
            mde = f"×{_f(r.mde)}" + (" (margin)" if r.kind == "equivalence" else "")
        elif r.claim == "C2":
            e = f"{100 * est:.1f} cm [{100 * r.ci_low:.1f}, {100 * r.ci_high:.1f}]" \
                if math.isfinite(est) else "-"
            mde = "-"
        else:
            e = f"{_pct(est)} [{_pct(r.ci_low)}, {_pct(r.ci_high)}]"
            mde = f"needs ≥ {_pct(r.mde)}" if math.isfinite(r.mde) else "unreachable"
        rows.append([src, r.test, r.statement, f"{int(r.n_a)} / {int(r.n_b)}", e, _p(r.p),
                     _p(r.p_holm), "yes" if r.significant else "no", mde])
    L += [md_table(["source", "test", "statement (b vs a)", "n a / b", "effect [95 % CI]",
                    "p", "Holm p", "significant", "MDE (80 %) / margin"], rows), ""]
    L += ["Effects: differences of means b − a (ms), ratios of within-cell sds b / a, shares "
          "of pairs won (C1), mean RMS track difference (C2). MDE: the smallest true effect the "
          f"test detects with {100 * an.power:.0f} % power at α = {an.alpha:g} (unadjusted); for "
          "the equivalence tests, the narrowest margin these data could establish; for C1, the "
          "share of wins needed for significance with these pairs.", ""]

    L += list(info.get("tracking_md", ()))  # issue 12: reproduce/tracking.py
    # ---- model mismatch (issue 11: only with vehicle_model = "complex") ----
    if res.tables.get("mismatch_models") is not None:
        from .mismatch import mismatch_markdown

        L += mismatch_markdown(res.tables)
    # ---- end of the model-mismatch hunk ----

    # ---- timings ----
    L += ["## Timings", ""]
    if info.get("machine"):
        L += [f"Machine: {info['machine']} (wall times compare only on one machine).", ""]
    if info.get("libraries"):
        L += [f"Libraries: {library_line(info['libraries'])} (a seed gives the same bits on one "
              "machine with these versions; across machines and versions the last bits may "
              "move, see docs/design-notes.md).", ""]
    tm = info["timings"]
    L += [md_table(["stage", "wall [s]"], [[k, f"{v:.1f}"] for k, v in tm.items()]), ""]
    per = info.get("per_record", {})
    if per:
        L += [md_table(["pipeline", "median s per record (identify call)"],
                       [[k, f"{v:.2f}"] for k, v in per.items()]), ""]
    return "\n".join(L) + "\n"


PARAM_KEYS = ("Tp", "Th", "td")


def _parameter_md(res: AnalysisResult, spec: ReproduceSpec, pipes: Sequence[Any]) -> list[str]:
    pt = res.tables["parameters"]
    allp = pt[pt.profile == "all"]
    srcs = ["true", *[p.key for p in pipes]]
    labels = {"true": "true", **{p.key: p.label for p in pipes}}
    head = ["road", "level", "n"] + [f"{labels[s]}: T_p / T_h / t_d mean ± sd [ms]"
                                      for s in srcs]
    rows = []
    for (kind, lv), g in allp.groupby(["road_kind", "level"], sort=False):
        cells = [kind, lv, int(g[g.source == "true"].n.iloc[0]) if (g.source == "true").any()
                 else "-"]
        for s in srcs:
            r = g[g.source == s]
            if not len(r):
                cells.append("-")
                continue
            r = r.iloc[0]
            cells.append(" / ".join(f"{_ms(r[f'mean_{q}'])} ± {_ms(r[f'sd_{q}'])}"
                                    for q in PARAM_KEYS))
        rows.append(cells)
    return ["Mean ± sd of the parameters per road kind and level (all profiles and cars; per "
            "profile in `tables/parameters.csv`):", "", md_table(head, rows), ""]


# --------------------------------------------------------------------------------------------
# JSON and publication
# --------------------------------------------------------------------------------------------
def _clean(v: Any) -> Any:
    if isinstance(v, dict):
        return {str(k): _clean(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_clean(x) for x in v]
    if isinstance(v, np.ndarray):
        return _clean(v.tolist())
    if isinstance(v, np.bool_):
        return bool(v)
    if isinstance(v, np.integer):
        return int(v)
    if isinstance(v, float | np.floating):
        return float(v) if math.isfinite(v) else None
    if isinstance(v, Path):
        return str(v)
    return v


def report_dict(spec: ReproduceSpec, res: AnalysisResult, info: Mapping[str, Any]
                ) -> dict[str, Any]:
    """``report.json``: ``results`` (deterministic for a seed) apart from ``timings``."""
    tables = {k: v.to_dict(orient="records") for k, v in res.tables.items()
              if v is not None and not k.startswith("timings")}
    results = {"verdicts": res.verdicts, "tables": tables, "bayes": res.bayes,
               "classification": res.classification, "spread_answer": res.spread_answer,
               "failures": res.failures, "fig5": res.fig5,
               "figures": {k: f"figures/{Path(v).name}" for k, v in res.figures.items()}}
    return _clean({"format": FORMAT, "format_version": 1, "spec": spec.to_dict(),
                   "command": info["command"], "package_version": info["version"],
                   "results": results,
                   "environment": {"machine": info.get("machine"),
                                   "libraries": info.get("libraries")},
                   "timings": {"stages": info["timings"],
                               "per_record": info.get("per_record"),
                               "analysis": res.timings}})


def write_tables(tables: Mapping[str, Any], folder: Path) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    for name, df in tables.items():
        if df is None:
            continue
        write_atomic(folder / f"{name}.csv", df.to_csv(index=False).encode())


def publish(out: Path, staging: Path) -> None:
    """Move a complete staging folder into ``out`` (see the module docstring)."""
    for name in ("report.md", "report.json"):
        with contextlib.suppress(FileNotFoundError):
            (out / name).unlink()
    for name in ("figures", "tables"):
        new = staging / name
        if not new.is_dir():
            continue
        old = out / name
        trash = out / f".old-{name}-{os.getpid()}"
        if old.exists():
            os.replace(old, trash)
        os.replace(new, old)
        shutil.rmtree(trash, ignore_errors=True)
    os.replace(staging / "report.json", out / "report.json")
    os.replace(staging / "report.md", out / "report.md")
    shutil.rmtree(staging, ignore_errors=True)


def write_staging(staging: Path, markdown: str, data: Mapping[str, Any],
                  tables: Mapping[str, Any]) -> None:
    write_tables(tables, staging / "tables")
    write_atomic(staging / "report.json", json_bytes(data))
    write_atomic(staging / "report.md", markdown.encode())


def load_report_json(path: Path) -> dict[str, Any]:
    return json.loads((Path(path) / "report.json").read_text())
