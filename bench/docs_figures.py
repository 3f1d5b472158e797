"""
Generate the figures of docs/benchmarks.md and docs/validation.md from the bench JSON.

Each figure comes from a file in bench/results/ that a bench wrote, and each table row names
that file with the machine's state of the run: the 1-minute load average at start and end, the
machine reference (`benchlib.reference_ms`: a fixed pure-Python loop, lower is faster) and the
CPU time the host took (steal), where the run recorded them. `--write` replaces every generated
block in the docs, `--check` exits 1 when a doc disagrees with the JSON
(test/test_docs_figures.py does the same):

    .venv/bin/python bench/docs_figures.py --write
"""
from __future__ import annotations

import argparse
import json
import math
import re
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / 'bench' / 'results'
DOCS = ROOT / 'docs'
BEGIN = '<!-- generated:{name} by bench/docs_figures.py from bench/results/*.json; do not edit -->'
END = '<!-- /generated:{name} -->'
SOURCE_HEADER = ('source: bench/results file; 1-min load average start → end; machine reference '
                 '(ms, lower is faster); host steal')


def ms(v, digits=3) -> str:
    """Format milliseconds."""
    return f'{v:.{digits}f} ms'


def x(v) -> str:
    """Format a ratio."""
    return f'{v:.1f}×' if v < 100 else f'{v:.0f}×'


def um(v) -> str:
    """Format micrometres (two significant digits below 100)."""
    return f'{v:.2g} µm' if v < 100 else f'{v:.0f} µm'


def mm(v, digits=3) -> str:
    """Format millimetres."""
    return f'{v:.{digits}f} mm'


def source(name: str, meta: dict, load: list | None = None) -> str:
    """Describe the run a row comes from: its file and the machine's state."""
    start, end = (load if load else (meta['loadavg_start'], meta['loadavg_end']))
    parts = [f'`{name}.json`', f'load {start[0]:.1f} → {end[0]:.1f}']
    if 'reference_ms' in meta:
        parts.append(f'reference {meta["reference_ms"]:g} ms')
    else:
        parts.append('reference not recorded')
    if 'cpu_steal_percent' in meta:
        parts.append(f'host steal {meta["cpu_steal_percent"]:g} %')
    return '; '.join(parts)


# -- speed (docs/benchmarks.md) --------------------------------------------------------------
def _prb(r) -> list:
    rows = []
    for key, what in (('one_segment', 'one-segment tip solve'),
                      ('three_segments', 'three segments, two fixtures, magnetic tip')):
        c = r[key]
        parts = []
        for start, label in (('warm', 'warm (from the previous solution)'),
                             ('cold', 'cold (from zero)'), ('jump', 'after a jump')):
            s = c[start]
            parts.append(f'{label} {ms(s["ours"]["median_ms"])} (p99 {ms(s["ours"]["p99_ms"])}) '
                         f'vs {ms(s["root_our_residual"]["median_ms"])} → '
                         f'**{x(s["speedup_vs_root_our_residual"])}**')
        naive = ', '.join(f'{k} {x(c[k]["speedup_vs_root_naive_residual"])}'
                          for k in ('warm', 'cold', 'jump'))
        rows.append((f'{what} ({c["unknowns"]} unknowns): ours vs scipy `root` (hybr, FD '
                     'Jacobian) on our own residual from the same start',
                     '; '.join(parts) + '. Against `root` on the literal Eqs. 1–15 (4×4 '
                     f'transforms, adjoints), same starts: {naive}'))
    return rows


def _path(r) -> list:
    rows = []
    for cname, label in (('cpu', 'CPU time of the estimating thread'), ('wall', 'wall time')):
        a, b = r['markers_at_marker_rate'][cname], r['markers_every_estimate'][cname]
        stages = ', '.join(f'{k} {v["median_ms"]:.3f}' for k, v in a['stages'].items())
        rows.append(('one estimate with all its messages, in-process (estimator_node\'s handler, '
                     f'fields 1 ms apart, markers at {r["marker_rate_hz"]:g} Hz), {label}',
                     f'median **{ms(a["total"]["median_ms"])}**, p99 '
                     f'{ms(a["total"]["p99_ms"])}; stage medians (ms): {stages}; markers with '
                     f'every estimate: median {ms(b["total"]["median_ms"])}'))
    for gap, g in r.get('after_idle', {}).items():
        base = r['markers_at_marker_rate']['cpu']['total']['median_ms']
        like = ' (as between fields at 100 Hz)' if abs(float(gap) - 0.009) < 1e-9 else ''
        rows.append((f'the same after idling: the thread asleep {float(gap) * 1e3:g} ms before '
                     f'each field{like}, CPU time',
                     f'median **{ms(g["cpu"]["median_ms"])}**, p99 {ms(g["cpu"]["p99_ms"])} '
                     f'({g["cpu"]["median_ms"] / base:.1f}× the back-to-back median)'))
    rows += _kernels(r)
    if 'tolerances' in r:
        parts = [f'{tol}: {t["residual_evaluations_per_estimate"]:.2f} residuals, session CPU '
                 f'{ms(t["session_cpu"]["median_ms"])}, forces within '
                 f'{t["max_force_change_N"] * 1e6:.2g} µN and shape within '
                 f'{t["max_shape_change_m"] * 1e9:.2g} nm of a 1e-13 solve'
                 for tol, t in sorted(r['tolerances'].items(), key=lambda kv: float(kv[0]))]
        rows.append((f'`solver_tolerance` (the default {r["solver_tolerance"]:g}), the session '
                     'on the same fields', '; '.join(parts)))
    return rows


def _med(stage) -> str:
    """Return a stage's median (ms), or '-' for a stage that did not run on that path."""
    m = None if not stage else stage.get('median_ms')
    return '-' if m is None else f'{m:.3f}'


def _kernels(r) -> list:
    """Return the rows of the compiled kernels against the pure path (`--kernels both`)."""
    by = r.get('by_kernels')
    if not by or set(by) != {'compiled', 'pure'}:
        return []
    c, p = by['compiled'], by['pure']
    if 'cpu' in c['markers_at_marker_rate']:                  # constraints mode
        def whole(k):
            return k['markers_at_marker_rate']['cpu']['total']['median_ms']

        def idle(k):
            return next(iter(k['after_idle'].values()))['cpu']['median_ms']
        stages = ', '.join(
            f'{n} {_med(c["markers_at_marker_rate"]["cpu"]["stages"].get(n))} / {_med(v)}'
            for n, v in p['markers_at_marker_rate']['cpu']['stages'].items())
        return [('the same, compiled kernels vs the pure path, fields alternating in one run, '
                 'CPU time', f'whole handler median **{ms(whole(c))}** vs {ms(whole(p))}; after '
                 f'a 9 ms idle **{ms(idle(c))}** vs {ms(idle(p))}; stage medians compiled / pure '
                 f'(ms): {stages}')]
    rows = []
    for key, label in (('with_new_shape', 'a field with a new tracked shape'),
                       ('between_shapes', 'a field between two shapes')):
        def whole(k):
            return k['markers_at_marker_rate'][key]['cpu']['total']['median_ms']

        def idle(k):
            return next(iter(k['after_idle'].values()))[key]['cpu']['median_ms']
        stages = ', '.join(
            f'{n} {_med(c["markers_at_marker_rate"][key]["cpu"]["stages"].get(n))} / '
            f'{_med(v)}' for n, v in p['markers_at_marker_rate'][key]['cpu']['stages'].items())
        rows.append((f'fused mode, in-process, {label} (fields 10 ms apart, a shape every '
                     f'{r.get("shape_every_fields", 3)}): compiled kernels vs the pure path in '
                     'one run, CPU time', f'whole handler median **{ms(whole(c))}** vs '
                     f'{ms(whole(p))}; after a 9 ms idle **{ms(idle(c))}** vs {ms(idle(p))}; '
                     f'stage medians compiled / pure (ms): {stages}'))
    cb = c['markers_at_marker_rate']['tracked_shape_callback']['cpu']
    pb = p['markers_at_marker_rate']['tracked_shape_callback']['cpu']
    rows.append(('fused mode: a tracked shape\'s own callback (checked and taken)',
                 f'median {ms(cb["median_ms"])} compiled, {ms(pb["median_ms"])} pure'))
    return rows


def _path_fused(r) -> list:
    return _kernels(r)


def _cpu(node: dict) -> str:
    t = node.get('thread_cpu_ms_per_field')
    parts = '' if not t else ' (' + ', '.join(f'{k} {v:.3f}' for k, v in t.items()) + ')'
    return f'{ms(node["cpu_ms_per_field"])}{parts}'


def _latency(r) -> list:
    def _steal(m):
        s = m.get('host_steal_percent')
        return '' if s is None else f'; host steal {s[0]:g}–{s[1]:g} % per block'

    rows = []
    mode = r.get('mode', 'constraints')
    for name, res in r['executors'].items():
        tag = f'{name} executor' + (' (the default)' if name == r['default_executor'] else '')
        if mode != 'constraints':
            tag = f'mode {mode}, a tracked shape at {r.get("shape_rate_hz", 30):g} Hz; {tag}'
        for rate, v in res.items():
            e, m = v['echo'], v['estimator']
            base = r.get('baseline_commit')
            others = [(f'baseline (commit {base})' if k == 'baseline' and base else k, w)
                      for k, w in v.get('versus_echo', {}).items()]
            if others:
                rows.append((f'at {float(rate):g} Hz ({tag}), each node against the echo',
                             '; '.join(f'{k}: answered **{100 * w["answered_vs_echo"]:.1f} %** '
                                       f'of what the echo answered, median '
                                       f'**{w["median_difference_ms"]:+.3f} ms**, p99 '
                                       f'**{w["p99_difference_ms"]:+.3f} ms** against the echo\'s'
                                       for k, w in others)))
            if rate == '100':
                rows.append(('estimator_node vs an echo node over DDS, same client, 100 Hz '
                             f'({tag})',
                             f'estimator median **{ms(m["latency"]["median_ms"])}**, p99 '
                             f'**{ms(m["latency"]["p99_ms"])}**; echo '
                             f'{ms(e["latency"]["median_ms"])} / {ms(e["latency"]["p99_ms"])}; '
                             f'difference of medians {ms(v["median_difference_ms"])}; node CPU '
                             f'per field {_cpu(m)} (echo {_cpu(e)}); load '
                             f'{m["loadavg_1min"]}{_steal(m)}'))
            else:
                rows.append((f'the same at {float(rate):g} Hz ({tag})',
                             'estimator answered '
                             f'**{100 * v["estimator_answered_vs_echo"]:.1f} %** of the fields '
                             f'the echo answered (echo: {100 * e["answered_fraction"]:.1f} % of '
                             f'{e["sent"]} sent); latency median {ms(m["latency"]["median_ms"])} '
                             f'/ echo {ms(e["latency"]["median_ms"])}; node CPU per field '
                             f'{_cpu(m)} (echo {_cpu(e)}); load {m["loadavg_1min"]}{_steal(m)}'))
    return rows


def _rod(r) -> list:
    g, b = r['grid'], r['baseline']
    grid = ', '.join(f'{v["median_s"]:.1f} s ({k} RK4 steps)' for k, v in g.items())
    speed = ' / '.join(x(v) for v in b['speedup_extrapolated'].values())
    rows = [('reference rod, 7776-case paper grid',
             f'{grid}; baseline {b["what"]}: {b["median_ms_per_case"]:.0f} ms per case timed on '
             f'{b["timed_cases"]} cases, **extrapolated** to the grid '
             f'({b["extrapolated_grid_s"]:.0f} s) → {speed} (extrapolated)')]
    k = r.get('kernels', {})
    if 'single_cold' in k:
        c, w, g = k['single_cold'], k['single_warm'], k['grid_pure']
        rows.append(('reference rod, one case at a time (as the simulated rig solves): compiled '
                     'march vs the pure path in one run',
                     f'cold **{c["compiled_median_ms"]:.2f} ms** vs {c["pure_median_ms"]:.1f} ms '
                     f'({x(c["ratio"])}); warm-started **{w["compiled_median_ms"]:.2f} ms** vs '
                     f'{w["pure_median_ms"]:.1f} ms ({x(w["ratio"])}), medians of {c["cases"]} '
                     f'grid cases, {c["steps"]} RK4 steps; the whole grid batched, '
                     f'{g["steps"]} steps: pure {g["seconds"]:.1f} s (once) vs compiled '
                     f'{g["compiled_median_s"]:.1f} s ({x(g["ratio"])})'))
    return rows


def _fit(r) -> list:
    f, b = r['fit'], r['baseline']
    walls = sorted(f['wall_s'])
    rows = [('five-parameter fit on the paper grid',
             f'{walls[len(walls) // 2]:.1f} s; baselines **extrapolated**: Nelder–Mead '
             f'({b["nm_nfev"]} evaluations on {b["nm_subset_cases"]} cases) ≈ '
             f'{b["nm_full_grid_estimate_s"]:.0f} s on the grid, per-case `root` ≈ '
             f'{b["per_case_naive_estimate_s"] / 3600:.1f} h')]
    links = [m for m in r['models'] if m['model'] == 'links']
    if links:
        best = min(links, key=lambda m: m['mean'])
        rows.append((f'one solve of the {best["links"]}-link model',
                     f'{best["cold_median_s"] * 1e3:.2f} ms cold, '
                     f'{best["warm_median_s"] * 1e3:.2f} ms warm'))
    return rows


#: the speed table of docs/benchmarks.md: bench name (= its JSON and its script) → rows
FORMATS = {'bench_prb': _prb, 'bench_estimate_path': _path,
           'bench_estimator_latency': _latency, 'bench_estimate_path_fused': _path_fused,
           'bench_estimator_latency_fused': _latency, 'bench_rod': _rod, 'bench_fit': _fit}


# -- accuracy (docs/validation.md) ------------------------------------------------------------
def _rod_accuracy(r) -> list:
    e = next(iter(r['table1_vs_rod'].values()))
    return [('Table 1 PRB vs the reference rod on the paper grid',
             f'mean tip error {mm(e["mean_mm"])}, worst {mm(e["max_mm"])} (the paper, Table 1 '
             'vs FEA: 0.488 mm)')]


def _fit_accuracy(r) -> list:
    f = r['fit']
    p = ', '.join(f'{v:.4g}' for v in f['params'])
    rows = [('five-parameter fit to the rod on the paper grid',
             f'mean tip error {mm(f["mean"] * 1e3)}, p99 {mm(f["p99"] * 1e3)} '
             f'(γ1, k_η2, k_η3, k_θ2, k_θ3 = {p})')]
    for m in r['models']:
        if m['model'] == 'general':
            rows.append((f'general {m["links"]}-link model ({m["free"]} free parameters), fit',
                         f'mean tip error {mm(m["mean"] * 1e3)}'))
    links = [m for m in r['models'] if m['model'] == 'links']
    if links:
        best = min(links, key=lambda m: m['mean'])
        rows.append((f'symmetric {best["links"]}-link model, fit',
                     f'mean tip error {mm(best["mean"] * 1e3)}'))
    return rows


ACCURACY = {'bench_rod': _rod_accuracy, 'bench_fit': _fit_accuracy}


def _figure_table(formats: dict, results: Path) -> str:
    lines = [f'| what | figure | {SOURCE_HEADER} |', '|---|---|---|']
    for name, fmt in formats.items():
        doc = _load(results, name)
        if doc is None:
            continue
        where = source(name, doc['meta'])
        for what, figure in fmt(doc['results']):
            lines.append(f'| {what} | {figure} | {where} |')
    return '\n'.join(lines)


def _load(results: Path, name: str) -> dict | None:
    path = Path(results) / f'{name}.json'
    return json.loads(path.read_text()) if path.exists() else None


def speed_table(results=RESULTS) -> str:
    """Return the speed table of every bench in FORMATS whose JSON is in `results`."""
    return _figure_table(FORMATS, results)


def accuracy_table(results=RESULTS) -> str:
    """Return the model-accuracy table (rod and fit) from their JSON."""
    return _figure_table(ACCURACY, results)


def lab_demo_table(results=RESULTS) -> str:
    """Return the five-seed table of the simulated-lab demo (bench/bench_lab_demo.py)."""
    doc = _load(results, 'lab_demo_seeds')
    r = doc['results']
    lines = ['| seed | positions-only: force / shape | fused + calibrated: force / shape | '
             'fused force errors inside 2σ (mean σ) | steps kept | force sensors vs truth |',
             '|---|---|---|---|---|---|']
    for seed, run in sorted(r['runs'].items(), key=lambda kv: int(kv[0])):
        p, f = run['positions_only'], run['fused']
        lines.append(f'| {seed} | {p["force_mN"]:.2f} mN / {p["shape_mm"]:.2f} mm | '
                     f'{f["force_mN"]:.2f} mN / {f["shape_mm"]:.2f} mm | '
                     f'{100 * f["inside_2sigma"]:.0f} % ({f["mean_sigma_mN"]:.2f} mN) | '
                     f'{run["samples"]} of {run["steps"]} | {run["sensors_mN"]:.2f} mN |')
    s = r['summary']
    lo, hi = s['inside_2sigma_range']
    lines.append(f'| mean (worst) | {s["positions_only_force_mN"]["mean"]:.2f} '
                 f'({s["positions_only_force_mN"]["worst"]:.2f}) mN / '
                 f'{s["positions_only_shape_mm"]["mean"]:.2f} '
                 f'({s["positions_only_shape_mm"]["worst"]:.2f}) mm | '
                 f'**{s["fused_force_mN"]["mean"]:.2f} ({s["fused_force_mN"]["worst"]:.2f}) mN / '
                 f'{s["fused_shape_mm"]["mean"]:.2f} ({s["fused_shape_mm"]["worst"]:.2f}) mm** | '
                 f'**{100 * s["inside_2sigma_pooled"]:.0f} %** pooled ({100 * lo:.0f}–'
                 f'{100 * hi:.0f} %) | | |')
    lines += ['', f'Source: {source("lab_demo_seeds", doc["meta"])}.']
    return '\n'.join(lines)


CLOSED_LOOP_RUNS = ('bench_control_closed_loop', 'bench_control_closed_loop_fixtures',
                    'bench_control_closed_loop_recheck')


def closed_loop_table(results=RESULTS) -> str:
    """Return the closed loop in the lab profile against the feed-forward alone, per run."""
    lines = ['| lab draw | circle RMS, true tip: default / `none` | step: final error, true tip: '
             'default / `none` | tracker samples on the circle | largest \\|B\\| | '
             f'{SOURCE_HEADER} |', '|---|---:|---:|---:|---:|---|']
    for name in CLOSED_LOOP_RUNS:
        doc = _load(results, name)
        if doc is None:
            continue
        for draw, run in doc['results']['closed_loop'].items():
            a, b = run['predictor'], run['none']
            label = draw.replace('lab_seed', 'seed ').replace('_', ', ')
            lines.append(f'| {label} | **{a["true_circle_rms_mm"]:.3f}** / '
                         f'{b["true_circle_rms_mm"]:.3f} mm | '
                         f'**{a["true_step_final_error_mm"]:.3f}** / '
                         f'{b["true_step_final_error_mm"]:.3f} mm | {a["meas_circle_samples"]} / '
                         f'{b["meas_circle_samples"]} | {a["max_field_mT"]:.1f} mT | '
                         f'{source(name, doc["meta"], _run_load(run))} |')
    return '\n'.join(lines)


def _run_load(run: dict) -> list | None:
    load = run.get('loadavg')
    return (load[0], load[-1]) if load else None


def registration_table(results=RESULTS) -> str:
    """Return the tracker's tip error raw and registered against the clamp, per lab draw."""
    doc = _load(results, 'bench_control_registration')
    lines = ['| lab draw | raw tracker, y z (RMS) | registered, y z (RMS) | registered, y z '
             '(worst frame) | raw, 3D | registered, 3D |', '|---|---:|---:|---:|---:|---:|']
    for draw, r in doc['results']['registration'].items():
        lines.append(f'| {draw} | {mm(r["raw_yz_rms_mm"])} | {mm(r["registered_yz_rms_mm"])} | '
                     f'{mm(r["registered_yz_max_mm"])} | {mm(r["raw_rms_mm"])} | '
                     f'{mm(r["registered_rms_mm"])} |')
    lines += ['', f'Source: {source("bench_control_registration", doc["meta"])}.']
    return '\n'.join(lines)


def mismatch_table(results=RESULTS) -> str:
    """Return the controller's step against the Cosserat rod off the PRB model."""
    doc = _load(results, 'bench_control')
    lines = ['| plant vs model | step | feed-forward only (`none`) | after 10 s | after 20 s | '
             'overshoot | to 0.1 mm |', '|---|---:|---:|---:|---:|---:|---:|']
    for case, r in doc['results']['mismatch'].items():
        reach = r['time_to_0.1mm_s']
        reach = '–' if reach is None or math.isnan(reach) else f'{reach:.1f} s'
        lines.append(f'| {case.replace("|", chr(92) + "|")} | {r["step_mm"]:.1f} mm | '
                     f'{r["ff_only_error_mm"]:.2f} mm | {um(r["error_10s_um"])} | '
                     f'{um(r["error_20s_um"])} | {r["overshoot_pct"]:.1f} % | {reach} |')
    lines += ['', f'Source: {source("bench_control", doc["meta"])}.']
    return '\n'.join(lines)


def circle_table(results=RESULTS) -> str:
    """Return the closed-loop circle without the pipeline (sim.mismatch.circle_response)."""
    doc = _load(results, 'bench_control_circle')
    lines = ['| measurements | controller | circle RMS | in y, z | step error |',
             '|---|---|---:|---:|---:|']
    for case, r in doc['results']['circle'].items():
        when, _, what = case.partition(': ')
        lines.append(f'| {when} | {what} | {mm(r["circle_rms_mm"], 2)} | '
                     f'{mm(r["circle_rms_yz_mm"], 2)} | {mm(r["step_error_mm"], 3)} |')
    lines += ['', f'Source: {source("bench_control_circle", doc["meta"])}.']
    return '\n'.join(lines)


def validation_set_table(results=RESULTS) -> str:
    """Return the validation set's variants by fixture count (bench/bench_validation_set.py)."""
    doc = _load(results, 'validation_set')
    r = doc['results']
    return (f'{r["markdown"].rstrip()}\n\n{len(r["frames"])} frames from seed {r["seed"]}. '
            f'Source: {source("validation_set", doc["meta"])}.')


def contact_search_table(results=RESULTS, name: str = 'contact_search') -> str:
    """Return the contact search on rod frames by contact count (bench/bench_contact_search.py)."""
    doc = _load(results, name)
    r = doc['results']
    curve = r['limit_median_mN'].get('0')
    limits = 'none drawn' if not curve else ', '.join(
        f'{float(np.interp(s, r["limit_arc_lengths_mm"], curve)):.2g} mN at {s:g} mm'
        for s in (15, 25, 35, 55, 72))
    return (f'{r["markdown"].rstrip()}\n\n{len(r["records"])} frames from seed {r["seed"]}, '
            f'{r["points"]} tracked points, {r["n_segments"]} PRB segments, at most '
            f'{r["max_contacts"]} contacts, Δχ² threshold {r["threshold"]:.1f}; detection limit '
            f'(median over the frames without a contact found): {limits}. '
            f'{_misfits(r["summary"]["all"])}{_search_failures(r["summary"]["all"])}'
            f'{_complete_frames(r["summary"]["all"])}{_rod_fit(r["summary"])}'
            f'Source: {source(name, doc["meta"])}.')


def _rod_fit(summary: dict) -> str:
    """Say what the reference rod's own fit of each frame, the count told, reaches (newer)."""
    every, two = summary['all'], summary['2']
    if not every.get('rod_fit_frames'):
        return ''
    return (f'The reference rod itself fitted to each frame with contacts (the truth\'s model, '
            f'the count told, started at the truth; {every["rod_fit_frames"]} frames), over '
            f'every truth contact: arc error {every["rod_fit_arc_error_mean_mm"]:.2f} mm, force '
            f'error {every["rod_fit_force_error_mean_mN"]:.1f} mN (two contacts: '
            f'{two["rod_fit_arc_error_mean_mm"]:.2f} mm, '
            f'{two["rod_fit_force_error_mean_mN"]:.1f} mN; their arc sigma, median, '
            f'{two["rod_fit_arc_sigma_median_mm"]:.1f} mm). ')


def _misfits(row: dict) -> str:
    """Say how many frames' fits failed the search's goodness-of-fit test (newer benches)."""
    if 'misfits' not in row:
        return ''
    return (f'Frames whose fit failed the goodness-of-fit test (the search\'s own flag, '
            f'`ContactSearchResult.fits`): {row["misfits"]}, {row["misfits_wrong"]} of them '
            'with the wrong count. ')


def _search_failures(row: dict) -> str:
    """Say in how many wrong frames the truth's contacts, held, fit better (newer benches)."""
    if 'search_failures' not in row:
        return ''
    wrong = round(row['frames'] * (1.0 - row['right_count']))
    return (f'Wrong frames where the truth\'s contacts, held at their arc lengths, fit the shape '
            f'better than the estimate by what the count\'s test takes (the search\'s failures, '
            f'not the information\'s): {row["search_failures"]} of {wrong}. ')


def _complete_frames(row: dict) -> str:
    """Say the matched contacts' errors with every truth contact found, and with one missed."""
    if 'complete' not in row:
        return ''

    def part(v: dict) -> str:
        if not v['contacts_matched']:
            return 'no contact matched'
        return (f'{v["contacts_matched"]} contacts, arc error {v["arc_error_mean_mm"]:.2f} mm, '
                f'inside 2σ: arc {100 * v["arc_inside_2sigma"]:.0f} %, force components '
                f'{100 * v["force_inside_2sigma"]:.0f} %')
    return (f'Matched contacts in the frames where every truth contact was found and nothing '
            f'else: {part(row["complete"])}; in the frames with a contact missed (excused or '
            f'not) or a false one: {part(row["incomplete"])}. ')


def contact_search_rings_table(results=RESULTS) -> str:
    """Return the contact search on the rod pressed against rings it is not told of."""
    return contact_search_table(results, 'contact_search_rings')


def contact_search_lab_table(results=RESULTS) -> str:
    """Return the contact search on rod frames drawn with the lab realism profile."""
    return contact_search_table(results, 'contact_search_lab')


def contact_resolution_table(results=RESULTS) -> str:
    """Return the detection limit, detection rate and two-contact resolution of the search."""
    doc = _load(results, 'contact_resolution')
    r = doc['results']
    return (f'{r["markdown"].rstrip()}\n\nF_lim: the median over {len(r["fields"])} fields of the '
            f'limit with no contact; found: one contact in a random direction, '
            f'{r["repeats"] * len(r["fields"])} frames a cell at {r["shape_sigma_mm"]:g} mm '
            'noise; '
            f'two found: two {r["pair_force_mN"]:g} mN contacts around {r["pair_mid_mm"]:g} mm, '
            f'both within {r["match_mm"]:g} mm and nothing else'
            f'{_pairs_rod_fit(r["pairs"])}. Seed {r["seed"]}, '
            f'{r["wall_seconds"]:.0f} s. Figure: `bench/results/contact_resolution.png`. '
            f'Source: {source("contact_resolution", doc["meta"])}.')


def _pairs_rod_fit(rows: list) -> str:
    """Say what the two-contact rows' rod fit is (benches that fitted it)."""
    if not any(x.get('rod_fit_frames') for x in rows):
        return ''
    return ('; the rod\'s own fit: the reference rod itself, the count told and started at the '
            'truth, fitted to every frame (its arc error over both contacts, and the median of '
            'their Gauss–Newton arc sigmas)')


def contact_live_table(results=RESULTS) -> str:
    """Return the contact demo's live search rate against the camera's (bench_contact_live)."""
    doc = _load(results, 'contact_live')
    r = doc['results']
    live, cpu, rep = r['live'], r['estimator_cpu'], r['report']
    after = live['result_after_field_ms']
    cams, coils = r.get('cameras'), r.get('coil_currents')
    cam = (f'{cams["rate_hz"]:.1f} /s ({cams["stalls"]} over {cams["stall_threshold_s"]:g} s)'
           if cams else '–')
    return '\n'.join([
        '| camera frames (intervals) | tracked shapes | searched shapes | search mean / max | '
        'result after its field, median / p95 | estimator CPU |',
        '|---:|---:|---:|---:|---:|---:|',
        f'| {cam} | {live["tracked_hz"]:.1f} /s | {live["searched_hz"]:.1f} /s | '
        f'{live["search_ms_mean"]:.0f} / {live["search_ms_max"]:.0f} ms | '
        f'{after["median"]:.0f} / {after["p95"]:.0f} ms | {cpu["cores"]:.2f} core |',
        '',
        f'`prb demo --scenario contact`, {r["steps"]} steps, {r["realism"]}, seed {r["seed"]}, '
        f'over the {live["window_s"]:.0f} s of the steps, the estimator at nice '
        f'{r["estimator_nice"]}; its report: right count {100 * rep["right_count_fraction"]:.0f} '
        f'% of {rep["frames"]} frames, arc error {rep["arc_error_mm"]:.2f} mm, force error '
        f'{rep["force_error_mN"]:.1f} mN. '
        + (f'The coil currents over the frames: {coils["total_variation_a_per_s"]:.1f} A/s of '
           f'total variation, at most {coils["max_abs_a"]:.1f} A. ' if coils else '')
        + f'{_full_rate(r)}{_node_cores(r)}'
        f'Source: {source("contact_live", doc["meta"])}.'])


def _full_rate(r: dict) -> str:
    """Say the rates over the seconds the cameras kept theirs (newer benches)."""
    fr = r.get('full_rate')
    if not fr or not fr['seconds']:
        return ''
    hold = f' (steps held {r["hold_s"]:g} s)' if r.get('hold_s') else ''
    return (f'In the {fr["seconds"]} of {fr["of_seconds"]} seconds the cameras delivered at least '
            f'{fr["least_frames"]} frames{hold}: {fr["cameras_hz"]:.1f} frames/s, tracked '
            f'{fr["tracked_hz"]:.1f}/s, searched {fr["searched_hz"]:.1f}/s. ')


def _node_cores(r: dict) -> str:
    """Say the CPU of every process of the live graph over the steps (newer benches)."""
    cores = r.get('node_cpu_cores')
    if not cores:
        return ''
    return ('CPU of each process over the steps (cores of the machine\'s 2): ' + ', '.join(
        f'{k} {v:.2f}' for k, v in sorted(cores.items(), key=lambda kv: -kv[1]))
        + f', {sum(cores.values()):.2f} in all. ')


def contact_node_table(results=RESULTS) -> str:
    """Return the searching node alone against the echo node (bench_estimator_latency_contact)."""
    doc = _load(results, 'bench_estimator_latency_contact')
    r = doc['results']
    ex = r['default_executor']
    (rate, per), = r['executors'][ex].items()
    sh, vs = per['shapes'], per['shapes_versus_echo']['estimator']
    est, echo = sh['estimator'], sh['echo']
    diag = r['nodes'][ex]['estimator']['diagnostics']

    def row(label: str, d: dict, fields: dict, versus: str = '') -> str:
        L = d['latency']
        return (f'| {label} | {d["answered"]} of {d["sent"]} ({d["answered_per_s"]:.2f} /s'
                f'{versus}) | {L["median_ms"]:.2f} / {L["p95_ms"]:.2f} / {L["max_ms"]:.1f} ms | '
                f'{d["cpu_ms_per_shape"]:.1f} ms | {100 * fields["answered_fraction"]:.1f} % |')
    return '\n'.join([
        '| node | tracked shapes answered | latency median / p95 / max | CPU per shape | '
        f'fields answered ({rate} Hz) |',
        '|---|---:|---:|---:|---:|',
        row('echo', echo, per['echo']),
        row('estimator_node, max_contacts 2', est, per['estimator'],
            f', {100 * vs["answered_vs_echo"]:.1f} % of the echo\'s'),
        '',
        f'The node alone, the echo node taking turns with it on the same DDS path '
        f'(`bench_estimator_latency.py --mode contact_search`): tracked shapes of '
        f'{len(r["frames"])} rod frames (0–2 contacts, {1e3 * r["shape_noise_m"]:g} mm noise) at '
        f'{r["shape_rate_hz"]:g} Hz, the frame changing every {r["frame_seconds"]:g} s, fields '
        f'at {rate} Hz (a node\'s CPU per shape includes the fields between). A shape is '
        f'answered by its search\'s found contacts; '
        f'{est["unanswered"]["never_used"]} were never searched (a newer one came during a '
        f'search: mean {float(diag["contact_search_ms_mean"]):.0f} ms, max '
        f'{float(diag["contact_search_ms_max"]):.0f} ms), and fields arriving during a search '
        f'are replaced by the newest. Source: '
        f'{source("bench_estimator_latency_contact", doc["meta"])}.'])


def lab_network_latency_table(results=RESULTS) -> str:
    """Return the latency across two machines of the lab network against one (per rate, node)."""
    doc = _load(results, 'bench_lab_network_latency')
    r = doc['results']
    lines = ['| rate | node | answered, across / one machine | median, across / one machine | '
             'p99, across / one machine | minus the echo: median, across / one machine |',
             '|---|---|---:|---:|---:|---:|']
    for rate, per in sorted(r['rates'].items(), key=lambda kv: int(kv[0])):
        both = per['cross_host_versus_loopback']
        for node in ('echo', 'estimator'):
            v = both[node]
            a, m, p = v['answered_fraction'], v['median_ms'], v['p99_ms']
            vs = v.get('versus_echo')
            minus = ('—' if vs is None else f'{vs["cross_host"]["median_difference_ms"]:.2f} / '
                     f'{vs["loopback"]["median_difference_ms"]:.2f} ms')
            label = 'echo' if node == 'echo' else 'estimator_node'
            lines.append(f'| {int(rate):g} Hz | {label} | '
                         f'{100 * a["cross_host"]:.2f} % / {100 * a["loopback"]:.2f} % | '
                         f'{m["cross_host"]:.2f} / {m["loopback"]:.2f} ms | '
                         f'{p["cross_host"]:.2f} / {p["loopback"]:.2f} ms | {minus} |')
    crossed = 'yes' if r['veth']['cross_host_crossed'] else 'NO'
    share = r['veth']['loopback_largest_cable_share']
    lines += ['', f'Every cross-machine run\'s fields and outputs crossed the cables: {crossed}; '
              f'the one-machine runs put at most {share:.4f} × their payload on them. '
              f'Source: {source("bench_lab_network_latency", doc["meta"])}.']
    return '\n'.join(lines)


#: doc file (relative to docs/) → {block name: generator}
BLOCKS = {
    'benchmarks.md': {'speed': speed_table},
    'validation.md': {'accuracy': accuracy_table, 'lab-demo': lab_demo_table,
                      'closed-loop': closed_loop_table, 'registration': registration_table,
                      'mismatch': mismatch_table, 'circle': circle_table,
                      'validation-set': validation_set_table,
                      'contact-search': contact_search_table,
                      'contact-search-rings': contact_search_rings_table,
                      'contact-search-lab': contact_search_lab_table,
                      'contact-resolution': contact_resolution_table,
                      'contact-live': contact_live_table,
                      'contact-node': contact_node_table},
    'lab-network.md': {'latency': lab_network_latency_table},
}


def block(name: str, make, results=RESULTS) -> str:
    """Return one generated block with its markers."""
    return f'{BEGIN.format(name=name)}\n{make(results)}\n{END.format(name=name)}'


def doc_with_figures(doc: str, text: str, results=RESULTS) -> str:
    """Return `text` (the doc `doc`) with each of its generated blocks made from `results`."""
    for name, make in BLOCKS[doc].items():
        pat = re.compile(re.escape(BEGIN.format(name=name)) + '.*?'
                         + re.escape(END.format(name=name)), re.S)
        if not pat.search(text):
            raise SystemExit(f'docs/{doc} has no block {BEGIN.format(name=name)!r} … '
                             f'{END.format(name=name)!r}')
        text = pat.sub(lambda _, n=name, m=make: block(n, m, results), text)
    return text


def main(argv=None) -> int:
    """Write or check the generated blocks of the docs."""
    ap = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    g = ap.add_mutually_exclusive_group(required=True)
    g.add_argument('--write', action='store_true')
    g.add_argument('--check', action='store_true')
    args = ap.parse_args(argv)
    stale = []
    for doc in BLOCKS:
        path = DOCS / doc
        text = path.read_text()
        new = doc_with_figures(doc, text)
        if new == text:
            continue
        if args.check:
            stale.append(str(path))
        else:
            path.write_text(new)
            print(f'wrote the figures of {path}')
    if stale:
        print(f'{", ".join(stale)} disagree with bench/results/*.json: run '
              'bench/docs_figures.py --write', file=sys.stderr)
        return 1
    return 0


if __name__ == '__main__':
    sys.exit(main())
