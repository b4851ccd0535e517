"""The learning benchmark's figure: minutes of practice until the mean of 3 returns reaches a threshold."""
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / 'bench'))
import learning  # noqa: E402


def record(ret, steps=200, terminated=False):
    return {'return': ret, 'steps': steps, 'terminated': terminated}


def test_a_run_reaches_the_threshold_when_three_returns_average_above_it():
    episodes = [record(-0.010), record(-0.008), record(-0.006), record(-0.006), record(-0.007)]
    # Means of 3: -0.008, -0.00667 (reached after 4 episodes = 800 steps = 0.667 min at 20 Hz).
    assert learning.minutes_to_threshold(episodes, -0.007, length=200) == pytest.approx(800 / 20 / 60)
    assert learning.minutes_to_threshold(episodes[:3], -0.007, length=200) is None


def test_leaving_the_arena_early_does_not_make_a_better_return():
    # Three episodes cut short at 100 steps with -0.004 each: -0.008 per full episode, not -0.004.
    short = [record(-0.004, steps=100) for _ in range(3)]
    assert learning.full_length_return(short[0], 200) == pytest.approx(-0.008)
    assert learning.minutes_to_threshold(short, -0.007, length=200) is None
    # A termination is charged for the steps it did not run already: counted as it is.
    assert learning.full_length_return(record(-0.5, steps=50, terminated=True), 200) == -0.5
    assert learning.episode_length() == 200   # the training config's time limit


def test_a_runs_summary_separates_the_warm_up_and_counts_truncated_episodes_at_full_length():
    records = [{**record(-0.010), 'warmup': True, 'reason': 'time_limit', 'saturated_action_fraction': 0.05},
               {**record(-0.004, steps=100), 'warmup': False, 'reason': 'left_arena',
                'saturated_action_fraction': 0.10},
               {**record(-0.006), 'warmup': False, 'reason': 'time_limit', 'saturated_action_fraction': 0.02}]
    summary = learning.run_summary(records, 200)
    assert summary['warmup_episodes'] == 1 and summary['learned_episodes'] == 2
    assert summary['warmup_mean_return'] == pytest.approx(-0.010)
    assert summary['learned_best_return'] == pytest.approx(-0.006)     # not the short episode's -0.004
    assert summary['learned_median_return'] == pytest.approx(-0.007)
    assert summary['last3_mean_return'] == pytest.approx(-0.008)
    assert summary['learned_saturation_median'] == pytest.approx(0.06)
    assert summary['learned_saturation_max'] == pytest.approx(0.10)
    assert summary['episode_ends'] == {'time_limit': 2, 'left_arena': 1}


def test_the_task_plot_draws_the_runs_that_have_episodes(tmp_path):
    import json
    run = tmp_path / 'turn-redq-s0'
    run.mkdir()
    records = [{**record(-400.0), 'warmup': True, 'reason': 'time_limit'}] * 3 + \
        [{**record(-100.0), 'warmup': False, 'reason': 'time_limit'}] * 3
    (run / 'episodes.jsonl').write_text(''.join(json.dumps(r) + '\n' for r in records))
    path = learning.plot_task(tmp_path, 'turn', 0, ['redq', 'td3'])      # td3 has no run: left out
    assert path == tmp_path / 'turn-s0.png' and path.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
    assert learning.plot_task(tmp_path, 'walk', 0, ['redq']) is None
    path = learning.plot_seeds(tmp_path, 'redq', ['stand', 'turn'], [0, 1])    # only turn seed 0 has a run
    assert path == tmp_path / 'redq-seeds.png' and path.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
    assert learning.plot_seeds(tmp_path, 'sac', ['turn'], [0]) is None


def test_a_run_resumed_over_two_calls_reports_their_wall_time_together(tmp_path, monkeypatch):
    """run_one with the graph replaced by a process that appends one full-length episode per call."""
    import json
    import subprocess
    run_dir = tmp_path / 'turn-redq-s0'
    episode = json.dumps({**record(-500.0), 'warmup': True, 'reason': 'time_limit'})
    real_popen = subprocess.Popen

    def fake_graph(command, **kwargs):
        run_dir.mkdir(exist_ok=True)
        script = f"open({str(run_dir / 'episodes.jsonl')!r}, 'a').write({episode!r} + '\\n')"
        return real_popen([sys.executable, '-c', script], **kwargs)
    monkeypatch.setattr(learning.subprocess, 'Popen', fake_graph)
    monkeypatch.setattr(learning, 'POLL_S', 0.05)
    first = learning.run_one('turn', 'redq', 0, 2, tmp_path, [])
    assert first['episodes'] == 1 and first['calls'] == 1
    second = learning.run_one('turn', 'redq', 0, 2, tmp_path, [])     # not finished: goes on
    assert second['episodes'] == 2 and second['calls'] == 2
    assert second['wall_minutes'] >= first['wall_minutes']
    assert learning.run_one('turn', 'redq', 0, 2, tmp_path, [])['calls'] == 2   # finished: not run again


def test_the_results_tables_list_each_run_and_the_median_over_the_seeds_that_reached_the_threshold():
    def result(task, algo, seed, minutes):
        return {'task': task, 'algorithm': algo, 'seed': seed, 'minutes_to_threshold': minutes,
                'threshold': learning.THRESHOLDS[task], 'practice_minutes': 5.0,
                'summary': {'warmup_episodes': 10, 'learned_episodes': 20, 'warmup_mean_return': -0.0107,
                            'learned_median_return': -0.0078, 'learned_best_return': -0.0064,
                            'last3_mean_return': -0.0066, 'learned_saturation_median': 0.02,
                            'learned_saturation_max': 0.11, 'episode_ends': {'time_limit': 28, 'left_arena': 2}}}
    runs = [result('stand', 'redq', 1, 5.28), result('stand', 'td3', 0, None), result('stand', 'redq', 0, 5.92),
            result('stand', 'redq', 2, None), {'task': 'turn', 'algorithm': 'redq', 'seed': 0, 'not_run': True}]
    lines = learning.results_markdown(runs).splitlines()
    run_rows = [line for line in lines if line.startswith('| stand |') and '(10 warm-up)' in line]
    assert [row.split(' | ')[1:3] for row in run_rows] == [['redq', '0'], ['redq', '1'], ['redq', '2'], ['td3', '0']]
    assert '| **5.92** (−0.007) | median 2 %, max 11 % | time_limit 28, left_arena 2 |' in run_rows[0]
    assert '| −0.0107 | −0.0078 |' in run_rows[0] and 'not reached' in run_rows[2]
    assert '| stand | redq | 3 | 2 | s0: 5.92, s1: 5.28, s2: not reached | **5.60** |' in lines
    assert '| stand | td3 | 1 | 0 | s0: not reached | — |' in lines
    assert not any(line.startswith('| turn |') for line in lines)        # not run: no row


def test_evaluation_runs_once_with_the_learners_evaluate_mode_and_gets_its_own_table(tmp_path, monkeypatch):
    """evaluate_run with the graph replaced by a process that appends what the learner's evaluation writes."""
    import json
    import subprocess
    run_dir = tmp_path / 'stand-redq-s0'
    run_dir.mkdir()
    commands = []
    real_popen = subprocess.Popen
    episodes = [{'episode': 40, 'return': -0.005, 'steps': 200, 'reason': 'time_limit', 'terminated': False,
                 'trained_episodes': 40},
                {'episode': 41, 'return': -0.003, 'steps': 100, 'reason': 'left_arena', 'terminated': False,
                 'trained_episodes': 40}]

    def fake_graph(command, **kwargs):
        commands.append(command)
        lines = ''.join(json.dumps(e) + '\n' for e in episodes)
        script = f"open({str(run_dir / 'evaluation.jsonl')!r}, 'a').write({lines!r})"
        return real_popen([sys.executable, '-c', script], **kwargs)
    monkeypatch.setattr(learning.subprocess, 'Popen', fake_graph)
    result = {'task': 'stand', 'algorithm': 'redq', 'seed': 0}
    learning.evaluate_run(result, tmp_path, 2, [])
    assert 'learner:evaluate:=true' in commands[0] and 'learner:episodes:=2' in commands[0]
    # The left-arena episode counts at its mean step reward over a full episode, as the threshold does.
    assert result['evaluation'] == {'episodes': 2, 'after_training_episodes': 40, 'mean_return': pytest.approx(-0.0055),
                                    'min_return': pytest.approx(-0.006), 'reaches_threshold': True,
                                    'episode_ends': {'time_limit': 1, 'left_arena': 1}}
    learning.evaluate_run(result, tmp_path, 2, [])
    assert len(commands) == 1                  # made once, reused
    row = [line for line in learning.results_markdown([{
        **result, 'minutes_to_threshold': 5.9, 'threshold': -0.007, 'practice_minutes': 5.9,
        'summary': {'warmup_episodes': 10, 'learned_episodes': 26, 'warmup_mean_return': -0.01,
                    'learned_median_return': -0.008, 'learned_best_return': -0.006, 'last3_mean_return': -0.0066,
                    'learned_saturation_median': 0.02, 'learned_saturation_max': 0.1,
                    'episode_ends': {'time_limit': 36}}}]).splitlines() if line.startswith('| stand | redq | 0 | 40 |')]
    assert row == ['| stand | redq | 0 | 40 | 2 | **−0.0055** | −0.006 | yes | time_limit 1, left_arena 1 |']
