from pathlib import Path

import pytest

from smog_drone_sim.scenario_stats import main

EXAMPLE_CSV = Path(__file__).resolve().parents[1] / 'scenarios' / 'fft07_surrogate.csv'


def _numbers(line):
    return [float(v) for v in line.split()[-4:]]


def test_default_report(capsys):
    assert main(['--seeds', '20']) == 0
    out = capsys.readouterr().out
    assert 'fft07-trial28-surrogate' in out
    assert 'max 298.851' in out and 'std 34.220' in out and 'mean 13.971' in out
    assert 'delta = 0.014 /m' in out and 'bias = over' in out and 'K = 1' in out
    lines = {ln[:34].strip(): ln for ln in out.splitlines()}
    assert _numbers(lines['paper Table II']) == [1.111, 2.154, 5.077, 8.072]
    ours = _numbers(lines['initial mean simulation error'])
    assert ours[0] == pytest.approx(1.111, rel=0.1) and ours[3] == pytest.approx(8.072, rel=0.1)


def test_field_and_options(capsys):
    assert main(['--field', str(EXAMPLE_CSV), '--seeds', '3', '--bias', 'none', '--K', '4',
                 '--delta', '0.02']) == 0
    out = capsys.readouterr().out
    assert 'bias = none, K = 4' in out and 'delta = 0.02 /m' in out and '3 seeds (0..2)' in out


def test_bad_field_is_an_error_not_a_traceback(tmp_path, capsys):
    bad = tmp_path / 'bad.csv'
    bad.write_text('x,y,ppm\n')
    assert main(['--field', str(bad)]) == 2
    assert 'header' in capsys.readouterr().err
    assert main(['--field', str(tmp_path / 'missing.csv')]) == 2


def test_plot(tmp_path, capsys):
    out = tmp_path / 'maps.png'
    assert main(['--seeds', '1', '--plot', str(out)]) == 0
    assert out.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
