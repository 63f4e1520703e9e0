"""experiments: one command end to end on a micro preset, its files, resume and its numbers."""
import csv
import json
import os

import numpy as np
import pytest

from smog_planner.experiments import config as C
from smog_planner.experiments import run as E
from smog_planner.experiments.sweep import Job

MICRO = C.Preset('micro', seeds=1, claim_seeds=2, steps=40, cells_steps=30, eval_episodes=2,
                 eval_every=20,
                 c51=dict(batch_size=8, buffer_capacity=200, learning_starts=20),
                 bench_episodes=3, distill_episodes=3)


def _rows(path):
    with open(path) as f:
        return list(csv.DictReader(f))


def test_hard_command_writes_its_report_and_resumes(tmp_path):
    out = str(tmp_path / 'hard')
    logs = []
    files = E.run_command('hard', MICRO, out, workers=0, log=logs.append)
    for k in ('results', 'summary_csv', 'summary_md', 'plot'):
        assert os.path.getsize(files[k]) > 0
    rows = _rows(files['results'])
    settings, methods = C.COMMANDS['hard']
    want = {(s.name, p, m, str(seed)) for s in settings() for p in ('train', 'heldout')
            for m in methods for seed in range(2)}
    assert {(r['setting'], r['plumes'], r['method'], r['seed']) for r in rows} == want
    for r in rows:  # each row is its job's block: means of the episodes' own numbers
        rec = json.load(open(os.path.join(out, 'jobs', Job(r['method'], r['setting'],
                                                           int(r['seed'])).key + '.json')))
        ep = rec['result']['eval'][r['plumes']]
        np.testing.assert_allclose(ep['ratio'], np.divide(ep['mae_a'], ep['mae_b']))
        assert float(r['ratio']) == pytest.approx(np.mean(ep['ratio']), rel=1e-9)
        assert float(r['mae_a']) == pytest.approx(np.mean(ep['mae_a']), rel=1e-9)
        assert int(r['episodes']) == 2
    md = open(files['summary_md']).read()
    assert 'micro preset' in md and '## Plumes: heldout' in md and 'DA-IQL-Cells' in md
    run = os.path.join(out, 'runs', Job('DA-IQL-Cells', 'hard-2x500-noise', 0).key)
    assert os.path.exists(os.path.join(run, 'checkpoint.pt'))
    assert any(n.startswith('events.out.tfevents') for n in os.listdir(os.path.join(run, 'tb')))
    logs.clear()
    E.run_command('hard', MICRO, out, workers=0, log=logs.append)
    assert '[sweep] 48 jobs: all already done (resumed)' in logs, logs[:3]


def test_planners_are_compared_episode_by_episode(tmp_path):
    """paired.csv: each planner's ratio minus the reference's on the same episode, over every
    episode of every seed; the rollout planner among them, and its decision time kept."""
    preset = MICRO.replace(seeds=2)
    out = str(tmp_path / 'planners')
    files = E.run_command('planners', preset, out, workers=0, log=lambda s: None)
    settings, methods = C.COMMANDS['planners']
    assert 'rollout_variance' in methods and C.REFERENCE in methods

    def ratios(method, setting, pset):
        return np.concatenate([json.load(open(os.path.join(out, 'jobs', Job(
            method, setting, seed).key + '.json')))['result']['eval'][pset]['ratio']
            for seed in range(2)])

    paired = _rows(files['paired_csv'])
    # against the cost-aware greedy and against the look-ahead planner
    assert {(r['reference'], r['setting'], r['plumes'], r['method']) for r in paired} == {
        (ref, s.name, p, m) for ref in (C.REFERENCE, C.LOOKAHEAD) for s in settings()
        for p in s.plume_sets for m in methods if m != ref}
    for r in paired:
        d = ratios(r['method'], r['setting'], r['plumes']) - \
            ratios(r['reference'], r['setting'], r['plumes'])
        assert int(r['episodes']) == d.size == 6
        assert float(r['diff_mean']) == pytest.approx(d.mean(), rel=1e-9, abs=1e-12)
        assert float(r['diff_lo']) <= float(r['diff_mean']) <= float(r['diff_hi'])
        assert float(r['wins']) == pytest.approx(np.mean((d < 0) + 0.5 * (d == 0)))
    md = open(files['summary_md']).read()
    assert 'to greedy_variance_per_m, episode by episode' in md and '| rollout_variance |' in md
    assert 'to rollout_variance, episode by episode' in md
    assert '2 seeds x 3 evaluation episodes' in md
    summary = _rows(files['summary_csv'])
    assert all(float(r['decide_ms_mean']) > 0 for r in summary)


def test_a_planners_numbers_are_its_episodes(tmp_path):
    """The stored evaluation is run_episode's, on the stated start cells and plumes."""
    from smog_drone_sim.family import family_plume
    from smog_planner.env import SmogParallelEnv
    from smog_planner.planners.policies import make_policy, run_episode
    s = C.Setting('t', n_drones=2, budget=500.0, noise=1.0, plumes='family')
    res = E.evaluate_policy(make_policy('lawnmower'), s, seed=1, count=2)
    env = SmogParallelEnv(s.mission())
    m = run_episode(env, make_policy('lawnmower'), seed=E.EVAL_SEED0 + 101,
                    options={'scenario': family_plume('heldout', 3)})
    assert res['heldout']['mae_a'][1] == m['mae_analysis']
    assert res['heldout']['ratio'][1] == m['mae_analysis'] / m['mae_background']
    assert set(res) == {'train', 'heldout'}


def test_curves_report_their_learning_curves(tmp_path):
    out = str(tmp_path / 'curves')
    micro = C.Preset('micro', seeds=1, claim_seeds=1, steps=40, cells_steps=30,
                     eval_episodes=1, eval_every=20,
                     c51=MICRO.c51, bench_episodes=1)
    files = E.run_command('curves', micro, out, workers=0, log=lambda s: None)
    rows = _rows(files['curves_csv'])
    assert {r['method'] for r in rows} == set(C.COMMANDS['curves'][1])
    assert sorted({int(r['step']) for r in rows}) == [0, 20, 40]
    rec = json.load(open(os.path.join(out, 'jobs', Job('DA-IQL-Diff', 'curve-1x2000', 0).key
                                      + '.json')))
    curve = rec['result']['training']['curve']
    got = [float(r['eval_mae_mean']) for r in rows
           if r['method'] == 'DA-IQL-Diff' and r['setting'] == 'curve-1x2000']
    np.testing.assert_allclose(got, curve['eval_mae_mean'], rtol=1e-9)


def test_cli_errors(capsys):
    with pytest.raises(SystemExit):
        E.main(['nosuch'])
    with pytest.raises(ValueError, match='preset'):
        E.run_command('table', 'nosuch')


def test_the_shipped_checkpoint_is_evaluated_beside_the_planners(tmp_path):
    micro = C.Preset('micro', seeds=1, claim_seeds=1, steps=0, cells_steps=0, eval_episodes=1,
                     eval_every=1, c51={}, bench_episodes=1)
    files = E.run_command('shipped', micro, str(tmp_path / 's'), workers=0, log=lambda s: None)
    rows = _rows(files['results'])
    assert {(r['setting'], r['plumes']) for r in rows if r['method'] == 'shipped'} == {
        ('default-3x2000', 'fft07'), ('default-3x2000-family', 'train'),
        ('default-3x2000-family', 'heldout')}
    # the learned planner flies the default mission far better than random
    by = {(r['method'], r['plumes']): float(r['ratio']) for r in rows}
    assert by[('shipped', 'fft07')] < 0.5 * by[('random', 'fft07')]


def test_the_protocol_reports_the_papers_table_ii_beside_its_own_rows(tmp_path):
    files = E.run_command('protocol', MICRO, str(tmp_path / 'protocol'), workers=0,
                          log=lambda s: None)
    assert {r['method'] for r in _rows(files['results'])} == {
        'random', C.REFERENCE, 'DA-IQL-Diff'}
    assert {r['setting'] for r in _rows(files['results'])} == {'paper-3x2000-a0.3'}
    md = open(files['summary_md']).read()
    # in ppm, and as a ratio to the paper's own initial error (2.154 ppm at alpha 0.3)
    assert '| DA-IQL-Diff, paper Table II | 0.1390 +- 0.0200 |' in md
    assert f'| random, paper Table II | {1.283 / 2.154:.4f} +- {0.235 / 2.154:.4f} |' in md
    assert '| initial error, paper Table II | 2.154 |' in md
