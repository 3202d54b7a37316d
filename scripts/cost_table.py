#!/usr/bin/env python3
"""Cost as the training data grows: batch `train` against `update`, with and without a budget.

Runs of the simulated office of 1000 frames each (cloudy, sunny, night, ... seeds 301..., skipping 310,
the test run's) are learned one after another, every frame trained on (`--every 1`). At step k
(k x 1000 training frames):
* batch: `place-recognition train` on runs 1..k;
* update: the previous step's update model `place-recognition update`d with run k (step 1: batch);
* budget: the same chain with `--budget B` support vectors per cue;
* update (near grid), with `--earlier`: the update chain with `--grid near`, the earlier search (the
  model's grid point and its neighbours), timed in the same run.
Batch and the unbudgeted update chains run up to `--full-up-to` frames, and batch only while the memory
fit of the earlier batch steps stays below 90 % of this machine's memory; past that only the budget chain
goes on (to 10k frames with `--runs 10`), the point being that it still fits and classifies as fast.
Each command runs as its own process: wall time, CPU time (user + system) and peak resident memory
(os.wait4) of the whole command, feature extraction included. Each model is then timed classifying
the frames of a test run (`place-recognition bench --no-peers`): the per-frame classification time of
each cue grows with its support vectors, which a budget holds fixed.

From the batch points the script fits peak memory = a + b N + c N^2 (features and kernel matrices) and
time = d N^p, and says where the fit crosses a 24 GB machine; those lines are extrapolations, marked as such.

    python scripts/cost_table.py --out build/cost --runs 10 --budget 1000 --plots docs/incremental
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

LIGHTS = ('cloudy', 'sunny', 'night')
GB = 1024 ** 3
KINDS = ('batch', 'update', 'update (near grid)', 'budget')
CHAINS = (('update', []), ('update (near grid)', ['--grid', 'near']))      # then the budget chain


def log(message: str) -> None:
    print(f'[{time.strftime("%H:%M:%S")}] {message}', flush=True)


def cli(*args: str) -> list[str]:
    return [sys.executable, '-m', 'place_recognition.cli', *args]


def measured(cmd: list[str], log_file: Path) -> dict:
    """Run `cmd` (its output to `log_file`); its wall and CPU seconds and peak resident memory."""
    t0 = time.perf_counter()
    with open(log_file, 'w') as out:
        proc = subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT)
        _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t0
    if os.waitstatus_to_exitcode(status) != 0:
        raise SystemExit(f'cost_table: {" ".join(cmd)} failed (see {log_file})')
    return {'wall_s': wall, 'cpu_s': usage.ru_utime + usage.ru_stime, 'peak_rss_gb': usage.ru_maxrss * 1024 / GB}


def file_part(kind: str) -> str:
    """The file name part of a kind of model ('update (near grid)' -> 'update-near-grid')."""
    return kind.replace(' (', '-').replace(')', '').replace(' ', '-')


def render(folder: Path, lighting: str, seed: int, frames: int) -> None:
    if (folder / 'places.lst').is_file():
        return
    log(f'rendering {folder} ({frames} frames, {lighting}, seed {seed})')
    subprocess.run(cli('simulate', str(folder), '--lighting', lighting, '--camera-height', '0.98', '--seed', str(seed),
                       '--frames', str(frames), '--quiet'), check=True, stdout=subprocess.DEVNULL)


def joined_list(runs: list[Path], out: Path) -> Path:
    """One places.lst of several runs (absolute paths)."""
    lines = []
    for run in runs:
        for line in (run / 'places.lst').read_text().splitlines():
            if line.strip():
                name, label = line.rsplit(' ', 1)
                lines.append(f'{(run / name).resolve()} {label}')
    out.write_text('\n'.join(lines) + '\n')
    return out


def model_facts(model: Path) -> dict:
    manifest = json.loads((model / 'model.json').read_text())
    svs = {cue['name']: int(cue['n_support']) for cue in manifest['cues']} if all(
        'n_support' in c for c in manifest['cues']) else {}
    size = sum(f.stat().st_size for f in model.iterdir() if f.is_file())
    return {'support_vectors': svs, 'size_mb': size / 1e6}


def classify_time(model: Path, test: Path, out: Path, frames: int) -> dict:
    subprocess.run(cli('bench', str(model), str(test / 'places.lst'), '--no-peers', '--frames', str(frames),
                       '--json', str(out), '--overwrite', '--quiet'), check=True, stdout=subprocess.DEVNULL)
    b = json.loads(out.read_text())
    return {'classify_ms': {k[:-len('_classify')]: v['median'] for k, v in b['stages_ms'].items()
                            if k.endswith('_classify')},
            'support_vectors': b.get('support_vectors', {})}


def fit(ns: np.ndarray, batch: list[dict]) -> dict:
    """Peak memory = a + b N + c N^2 (features grow with N, kernel matrices with N^2) and time = d N^p
    through the batch points (least squares), and the N where the memory fit reaches 24 GB."""
    rss = np.array([b['peak_rss_gb'] for b in batch])
    wall = np.array([b['wall_s'] for b in batch])
    design = np.stack([np.ones_like(ns), ns, ns ** 2], 1) if len(ns) >= 3 else np.stack([np.ones_like(ns), ns ** 2], 1)
    coef = np.linalg.lstsq(design, rss, rcond=None)[0]
    rss_gb = [float(x) for x in coef] if len(coef) == 3 else [float(coef[0]), 0.0, float(coef[1])]
    memory = lambda n: fitted_memory(rss_gb, n)     # noqa: E731
    p, logd = np.polyfit(np.log(ns), np.log(wall), 1)
    grid = np.arange(ns[-1], 200_001, 100.0)
    over = grid[memory(grid) >= 24]
    n24 = float(over[0]) if len(over) else float('inf')
    at = {int(n): {'peak_rss_gb': float(memory(n)), 'wall_h': float(np.exp(logd) * n ** p / 3600)}
          for n in (5000, 10000, 20000) if n > ns[-1]}
    return {'rss_gb': rss_gb, 'time_exponent': float(p), 'frames_at_24_gb': n24,
            'extrapolated': at}


def fitted_memory(rss_gb: list[float], frames):
    """Peak memory (GB) the fit's coefficients [a, b, c] give for `frames` (a number or an array)."""
    a, b, c = rss_gb
    return a + b * frames + c * frames * frames


def batch_fit(steps: list[dict]) -> dict | None:
    """`fit` through the steps that have a batch measurement (None without any)."""
    with_batch = [s for s in steps if 'batch' in s]
    if not with_batch:
        return None
    return fit(np.array([s['frames'] for s in with_batch], np.float64), [s['batch'] for s in with_batch])


def memory_gb() -> float:
    """This machine's memory (GB), from /proc/meminfo."""
    for line in Path('/proc/meminfo').read_text().splitlines():
        if line.startswith('MemTotal:'):
            return int(line.split()[1]) * 1024 / GB
    return float('inf')


def fits(steps: list[dict], frames: int) -> bool:
    """Whether batch training on `frames` frames is expected to fit 90 % of this machine's memory,
    by the fit through the earlier batch steps (always, with fewer than three)."""
    if sum('batch' in s for s in steps) < 3:
        return True
    expected = fitted_memory(batch_fit(steps)['rss_gb'], frames)
    if expected < 0.9 * memory_gb():
        return True
    log(f'batch on {frames} frames is not run: the memory fit expects {expected:.1f} GB of {memory_gb():.1f}')
    return False


def table(results: dict) -> str:
    rows = ['| training frames | model | wall (s) | CPU (s) | peak memory (GB) | SV crfh | SV sift | size (MB) '
            '| classify crfh (ms) | classify sift (ms) |', '|' + '---|' * 10]
    for step in results['steps']:
        for kind in KINDS:
            r = step.get(kind)
            if r is None:
                continue
            sv, ms = r['support_vectors'], r['classify_ms']
            rows.append(f"| {step['frames']} | {kind} | {r['wall_s']:.0f} | {r['cpu_s']:.0f} | {r['peak_rss_gb']:.2f} "
                        f"| {sv.get('crfh', '')} | {sv.get('sift', '')} | {r['size_mb']:.1f} "
                        f"| {ms.get('crfh', float('nan')):.2f} | {ms.get('sift', float('nan')):.2f} |")
    f = results['fit']
    a, b, c = f['rss_gb']
    rows += ['', f"Fitted through the batch points (extrapolation, not measured): peak memory {a:.2f} GB "
                 f"+ {b * 1e3:.3f} GB per 1000 frames + {c * 1e6:.3f} GB per (1000 frames)^2, time growing as "
                 f"N^{f['time_exponent']:.2f}; the memory fit reaches 24 GB at about {f['frames_at_24_gb']:,.0f} "
                 "frames.", '',
             '| training frames | batch peak memory (GB, fitted) | batch wall (h, fitted) |', '|---|---|---|']
    rows += [f"| {n} | {v['peak_rss_gb']:.1f} | {v['wall_h']:.2f} |" for n, v in f['extrapolated'].items()]
    return '\n'.join(rows) + '\n'


def plot(results: dict, folder: Path) -> None:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    folder.mkdir(parents=True, exist_ok=True)
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.6))
    for kind, style in (('batch', 'o-'), ('update', 's--'), ('update (near grid)', 'x--'), ('budget', '^:')):
        pts = [(s['frames'], s[kind]) for s in results['steps'] if kind in s]
        n = [p[0] for p in pts]
        axes[0].plot(n, [p[1]['wall_s'] for p in pts], style, label=kind)
        axes[1].plot(n, [p[1]['peak_rss_gb'] for p in pts], style, label=kind)
        axes[2].plot(n, [sum(p[1]['classify_ms'].values()) for p in pts], style, label=kind)
    last = max(s['frames'] for s in results['steps'])
    batch_last = max(s['frames'] for s in results['steps'] if 'batch' in s)
    if last > batch_last:               # where batch was not run: its memory fit, and the machine's memory
        n = np.linspace(batch_last, last, 50)
        axes[1].plot(n, fitted_memory(results['fit']['rss_gb'], n), color='C0', alpha=0.5, lw=1,
                     label='batch (fit, not run)')
        axes[1].axhline(memory_gb(), color='k', lw=0.8, ls='--', label=f'this machine ({memory_gb():.0f} GB)')
    for ax, title in zip(axes, ('wall time of the command (s)', 'peak memory (GB)',
                                'classification, both cues (ms per frame)')):
        ax.set_xlabel('training frames')
        ax.set_title(title, fontsize=10)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(folder / 'cost.png', dpi=110)
    plt.close(fig)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--out', default='build/cost')
    ap.add_argument('--runs', type=int, default=3, help='runs of --frames frames (steps)')
    ap.add_argument('--frames', type=int, default=1000)
    ap.add_argument('--budget', type=int, default=1000, help='support vectors per cue of the budget chain')
    ap.add_argument('--test-frames', type=int, default=100)
    ap.add_argument('--workers', type=int, default=2)
    ap.add_argument('--plots', default=None, help='folder for cost.png')
    ap.add_argument('--full-up-to', type=int, default=5000,
                    help='training frames up to which batch and the unbudgeted update chain run too')
    ap.add_argument('--earlier', action='store_true',
                    help='also the update chain with --grid near (the earlier search)')
    ap.add_argument('--report-only', action='store_true', help='only write the table and plot from OUT/results.json')
    args = ap.parse_args()
    out = Path(args.out)
    if args.report_only:
        results = json.loads((out / 'results.json').read_text())
        (out / 'table.md').write_text(table(results))
        if args.plots:
            plot(results, Path(args.plots))
        print(table(results))
        return 0
    out.mkdir(parents=True, exist_ok=True)
    runs = [out / f'r{k + 1}' for k in range(args.runs)]
    for k, run in enumerate(runs):
        render(run, LIGHTS[k % len(LIGHTS)], 301 + k + (k >= 9), args.frames)     # 310 is the test run's seed
    test = out / 'test'
    render(test, 'cloudy', 310, args.test_frames)
    common = ['--every', '1', '--workers', str(args.workers), '--quiet']
    results = {'frames_per_run': args.frames, 'budget': args.budget, 'workers': args.workers,
               'earlier': bool(args.earlier), 'steps': []}
    kept = out / 'results.json'
    if kept.is_file():              # the steps of an earlier run with the same settings are kept (a longer run goes on)
        earlier = json.loads(kept.read_text())
        if all(earlier.get(k) == results[k] for k in ('frames_per_run', 'budget', 'workers', 'earlier')):
            results['steps'] = earlier['steps'][:args.runs]
            log(f'keeping steps 1..{len(results["steps"])} of {kept}')
    previous = {}
    if results['steps']:
        done = len(results['steps'])
        previous = {kind: out / f'{file_part(kind)}{done}' if done > 1 else out / 'batch1' for kind in KINDS[1:]}
    for k in range(len(results['steps']) + 1, args.runs + 1):
        step = {'frames': k * args.frames}
        data = joined_list(runs[:k], out / f'train{k}.lst')
        batch = out / f'batch{k}'
        full = k * args.frames <= args.full_up_to
        models = {}
        if full and fits(results['steps'], k * args.frames):
            log(f'step {k}: batch train on {k * args.frames} frames')
            step['batch'] = measured(cli('train', str(data), '--out', str(batch), '--overwrite', *common),
                                     out / f'batch{k}.log')
            models['batch'] = batch
        if k > 1:
            chains = (CHAINS if args.earlier else CHAINS[:1]) + (('budget', ['--budget', str(args.budget)]),)
            for kind, extra in chains if full else chains[-1:]:
                log(f'step {k}: {kind} of {previous[kind]} with {runs[k - 1]}')
                model = out / f'{file_part(kind)}{k}'
                step[kind] = measured(cli('update', str(previous[kind]), str(runs[k - 1] / 'places.lst'), '--out',
                                          str(model), '--overwrite', *extra, *common),
                                      out / f'{file_part(kind)}{k}.log')
                models[kind] = model
        for kind, model in models.items():
            step[kind].update(model_facts(model))
            step[kind].update(classify_time(model, test, out / f'bench_{file_part(kind)}{k}.json', args.test_frames))
            log(f"step {k} {kind}: {step[kind]['wall_s']:.0f} s, {step[kind]['peak_rss_gb']:.2f} GB, "
                f"SV {step[kind]['support_vectors']}, classify {step[kind]['classify_ms']}")
        previous = {kind: models.get(kind, models.get('batch')) for kind in KINDS[1:]}
        results['steps'].append(step)
        (out / 'results.json').write_text(json.dumps(results, indent=1))
    # classification times of every model measured again side by side (round robin, the lower of two
    # medians): the machine's speed drifts over the hour a run takes, and these times are compared across steps
    log('classification time of every model, side by side')
    for _ in range(2):
        for step in results['steps']:
            for kind in KINDS:
                if kind in step:
                    k = step['frames'] // args.frames
                    again = classify_time(out / f'{file_part(kind)}{k}', test, out / f'bench_{file_part(kind)}{k}.json',
                                          args.test_frames)
                    step[kind]['classify_ms'] = {c: min(v, step[kind].get('classify_again_ms', {}).get(c, v))
                                                 for c, v in again['classify_ms'].items()}
                    step[kind]['classify_again_ms'] = step[kind]['classify_ms']
    results['fit'] = batch_fit(results['steps'])
    (out / 'results.json').write_text(json.dumps(results, indent=1))
    (out / 'table.md').write_text(table(results))
    if args.plots:
        plot(results, Path(args.plots))
    print(table(results))
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
