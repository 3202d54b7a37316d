"""scripts/cost_table.py: the memory and time fit through the batch steps, the rule that decides whether
batch training is still run at a step, and the table it writes into the docs."""

import numpy as np
import pytest


@pytest.fixture(scope='module')
def script(project_script):
    return project_script('cost_table')


def _step(frames: int, rss: float, wall: float) -> dict:
    return {'frames': frames, 'batch': {'wall_s': wall, 'cpu_s': 2 * wall, 'peak_rss_gb': rss,
                                        'support_vectors': {'crfh': frames // 2, 'sift': frames // 2},
                                        'size_mb': frames / 50, 'classify_ms': {'crfh': 0.5, 'sift': 20.0}}}


def _quadratic(n: float) -> float:
    return 0.5 + 0.4e-3 * n + 0.3e-6 * n * n


def test_the_fit_recovers_a_quadratic_memory_and_a_power_law_time(script):
    ns = np.array([1000.0, 2000.0, 3000.0, 4000.0])
    steps = [_step(int(n), _quadratic(n), 3e-4 * n ** 1.8) for n in ns]
    f = script.fit(ns, [s['batch'] for s in steps])
    assert f['rss_gb'] == pytest.approx([0.5, 0.4e-3, 0.3e-6], rel=1e-6)
    assert f['time_exponent'] == pytest.approx(1.8, rel=1e-6)
    # 0.5 + 0.4 n + 0.3 n^2 = 24 (n in thousands) at n = 8.20; the search steps by 100 frames
    assert f['frames_at_24_gb'] == pytest.approx(8300, abs=1)
    assert f['extrapolated'][10000]['peak_rss_gb'] == pytest.approx(_quadratic(10000))


def test_batch_runs_while_the_fit_stays_below_nine_tenths_of_the_machine(script, monkeypatch):
    monkeypatch.setattr(script, 'memory_gb', lambda: 24.0)
    steps = [_step(n, _quadratic(n), n / 10) for n in (1000, 2000, 3000)]
    assert script.fits(steps[:2], 50_000)            # fewer than three points: no fit, it is run
    assert script.fits(steps, 7000)                  # 17.0 GB < 21.6
    assert not script.fits(steps, 8000)              # 22.9 GB >= 21.6
    steps.append({'frames': 4000, 'budget': steps[0]['batch']})     # a budget-only step adds no point
    assert script.fits(steps, 7000)


def test_the_table_lists_the_measured_rows_then_the_extrapolation(script):
    steps = [_step(n, _quadratic(n), n / 10) for n in (1000, 2000, 3000)]
    steps.append({'frames': 4000, 'budget': dict(steps[0]['batch'], wall_s=150.0)})
    results = {'steps': steps, 'fit': script.fit(np.array([1000.0, 2000.0, 3000.0]), [s['batch'] for s in steps[:3]])}
    text = script.table(results)
    rows = [line for line in text.splitlines() if line.startswith('| ')]
    assert rows[1].startswith('| 1000 | batch | 100 |') and rows[4].startswith('| 4000 | budget | 150 |')
    assert 'extrapolation, not measured' in text
    assert '| 10000 | 34.5 |' in text               # 0.5 + 4 + 30 GB
