"""Benchmark: simulated minutes of practice until each algorithm reaches a return threshold on RealAnt.

Runs the real training graph (realant_sim in lockstep with rendering, aruco_pose, reward_monitor,
learner; the episode logger is left out to spare the disk) once per (task, algorithm, seed), reads the
learner's episodes.jsonl, and reports the practice time (control steps / 20 Hz) until the mean return
of the last 3 episodes first reaches the task's threshold (an episode cut short by leaving the arena
counted at its mean step reward over a full episode: `full_length_return`). REDQ, TD3 and SAC run in the same call of
the script, so their figures compare on the same machine. Prints one JSON line.

    tools/with_env python bench/learning.py --tasks stand turn walk --algos redq td3 sac --seeds 0 1 2 \\
        --episodes 60

A full run (3 tasks × 3 algorithms × 3 seeds × 60 episodes) takes many hours on 2 CPU cores (REDQ makes
4,000 updates per episode); see docs/BENCHMARKS.md for what was run. So the grid is resumable, run by
run: each (task, algorithm, seed) run keeps its directory under --out, a finished run's result.json is
reused by the next call, and an interrupted run resumes from its learner checkpoint. A run stops as
soon as it reaches its threshold (--run-to-the-end to keep going), since the figure is the time to it.
Runs go seed by seed, REDQ first, so an interrupted grid has the most comparable figures.
With --evaluate N, each finished run's last checkpoint then acts N episodes without exploration (the
learner's `evaluate` mode: nothing trained or stored), once; results.md gets a table of those.
With --jobs N, N runs go at once, each graph on its own ROS_DOMAIN_ID (from ROS_DOMAIN_ID, default 150,
upwards); a graph takes about 1.5 cores while it acts, one core while it trains, so N = cores / 2.
"""
import argparse
import concurrent.futures
import json
import os
import platform
import queue
import signal
import subprocess
import threading
import time
from pathlib import Path

import numpy as np
import yaml
from tqdm import tqdm

ROOT = Path(__file__).resolve().parents[1]
GRAPH = ROOT / 'src/realant_bringup/config/realant_sim_train.yaml'
# Return thresholds per 200-step episode (see docs/BENCHMARKS.md for what they mean physically). Each
# lies above what 3 episodes in a row of the random warm-up policy reached in 300 episodes through the
# camera model (`bench/learner_ablation.py --reference-random 300`; best 3-episode means: turn -209,
# walk 4.2), so reaching it is learning, not luck: turn -100 (facing the target within about 6 s and
# holding), walk 10 (5 cm/s forward on average, 0.5 m per full episode).
THRESHOLDS = {'stand': -0.007, 'turn': -100.0, 'walk': 10.0}
WINDOW = 3
POLL_S = 5.0                    # how often a running graph's episodes are checked against the threshold
RUNNING = set()                 # graphs running now, stopped together on Ctrl-C or SIGTERM
RUNNING_LOCK = threading.Lock()
STOPPING = threading.Event()    # set on Ctrl-C / SIGTERM: no run stopped then is recorded as finished


def episode_length():
    """The reward monitor's time limit in the training config (steps)."""
    return int(yaml.safe_load(GRAPH.read_text())['/**/reward_monitor']['ros__parameters']['max_steps'])


def full_length_return(record, length):
    """An episode's return on the scale of a full-length one, which is what the thresholds are.

    An episode truncated early (the robot left the arena) summed fewer steps; stand's and turn's rewards
    are never positive, so taken as it is, leaving the arena early would score better. Its return is
    scaled by length / steps (its mean step reward over a full episode). A time limit is full length,
    and a termination is already charged for the steps it did not run.
    """
    if record['terminated'] or record['steps'] >= length or record['steps'] == 0:
        return record['return']
    return record['return'] * length / record['steps']


def minutes_to_threshold(episodes, threshold, control_rate_hz=20.0, length=None):
    length = length or episode_length()
    steps = np.cumsum([e['steps'] for e in episodes])
    returns = np.array([full_length_return(e, length) for e in episodes])
    for i in range(WINDOW - 1, len(episodes)):
        if returns[i - WINDOW + 1:i + 1].mean() >= threshold:
            return float(steps[i] / control_rate_hz / 60.0)
    return None


def run_summary(records, length):
    """What docs/BENCHMARKS.md's results table shows of one run: returns (full length) of the random
    warm-up and of the learned episodes, how often the actor saturated, and how episodes ended."""
    warmup = [full_length_return(r, length) for r in records if r.get('warmup')]
    learned = [r for r in records if not r.get('warmup')]
    returns = [full_length_return(r, length) for r in learned]
    saturation = [r['saturated_action_fraction'] for r in learned if 'saturated_action_fraction' in r]
    reasons = {}
    for r in records:
        reasons[r['reason']] = reasons.get(r['reason'], 0) + 1

    def rounded(value):
        return None if value is None else float(np.format_float_positional(value, precision=3, fractional=False))
    return {'warmup_episodes': len(warmup), 'learned_episodes': len(learned),
            'warmup_mean_return': rounded(np.mean(warmup)) if warmup else None,
            'learned_median_return': rounded(np.median(returns)) if returns else None,
            'learned_best_return': rounded(max(returns)) if returns else None,
            'last3_mean_return': rounded(np.mean([full_length_return(r, length) for r in records[-WINDOW:]]))
            if records else None,
            'learned_saturation_median': round(float(np.median(saturation)), 3) if saturation else None,
            'learned_saturation_max': round(float(max(saturation)), 3) if saturation else None,
            'episode_ends': reasons}


def read_records(run_dir):
    path = run_dir / 'episodes.jsonl'
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()] if path.exists() else []


def bringup_command(out_dir, task, algo, seed, run_dir, params, log_dir='logs'):
    """The bringup of the training graph without its episode logger (spares the disk), for one run."""
    graph = out_dir / f'graph_without_logger_{task}-{algo}-s{seed}.yaml'
    graph.write_text(GRAPH.read_text().replace(', "graph_common/episode_logger"]', ']').replace(
        'console: ["learner"]', 'console: []'))
    params = [f'reward_monitor:task:={task}', f'reward_monitor:algorithm:={algo}', f'learner:algorithm:={algo}',
              f'learner:seed:={seed}', f'reward_monitor:seed:={seed}', f'learner:run_dir:={run_dir}', *params]
    command = ['ros2run', 'graph_common', 'bringup', str(graph), '--log-dir', str(run_dir / log_dir)]
    for p in params:
        command += ['--param', p]
    return command


def graph_environment(domain_id):
    env = dict(os.environ)
    if domain_id is not None:
        env['ROS_DOMAIN_ID'] = str(domain_id)
    return env


def evaluate_run(result, out_dir, episodes, extra_params, domain_id=None):
    """`episodes` deterministic episodes of a finished run's last checkpoint (learner `evaluate`), once:
    result['evaluation'] from its evaluation.jsonl (full-length returns, as the threshold counts them)."""
    task, algo, seed = result['task'], result['algorithm'], result['seed']
    run_dir = out_dir / f'{task}-{algo}-s{seed}'
    log_path = run_dir / 'evaluation.jsonl'

    def records():
        return [json.loads(line) for line in log_path.read_text().splitlines() if line.strip()] \
            if log_path.exists() else []
    missing = episodes - len(records())
    if missing > 0:
        if STOPPING.is_set():
            raise KeyboardInterrupt('stopping')
        command = bringup_command(out_dir, task, algo, seed, run_dir,
                                  ['learner:evaluate:=true', f'learner:episodes:={missing}', *extra_params],
                                  log_dir='logs-evaluation')
        with open(out_dir / f'{task}-{algo}-s{seed}.log', 'a') as log:
            process = subprocess.Popen(command, stdout=log, stderr=subprocess.STDOUT,
                                       env=graph_environment(domain_id))
            with RUNNING_LOCK:
                RUNNING.add(process)
            try:
                process.wait()
            finally:
                with RUNNING_LOCK:
                    RUNNING.discard(process)
        if STOPPING.is_set():
            raise KeyboardInterrupt(f'evaluation of {task}-{algo}-s{seed} was stopped')
    evaluated = records()[:episodes]
    length = episode_length()
    returns = [full_length_return(r, length) for r in evaluated]
    ends = {}
    for r in evaluated:
        ends[r['reason']] = ends.get(r['reason'], 0) + 1
    result['evaluation'] = {
        'episodes': len(evaluated), 'after_training_episodes': evaluated[0]['trained_episodes'] if evaluated else None,
        'mean_return': float(np.mean(returns)) if returns else None,
        'min_return': float(np.min(returns)) if returns else None,
        'reaches_threshold': bool(returns) and float(np.mean(returns)) >= THRESHOLDS[task],
        'episode_ends': ends}
    return result


def run_one(task, algo, seed, episodes, out_dir, extra_params, stop_at_threshold=True, report_only=False,
            domain_id=None):
    run_dir = out_dir / f'{task}-{algo}-s{seed}'
    result_path = run_dir / 'result.json'
    if result_path.exists():
        result = json.loads(result_path.read_text())
        # (Recomputed from the run's records, so a changed threshold applies to earlier runs too.)
        records = read_records(run_dir)
        result.update(minutes_to_threshold=minutes_to_threshold(records, THRESHOLDS[task]),
                      threshold=THRESHOLDS[task], summary=run_summary(records, episode_length()))
        # Finished: all its episodes run, or the threshold reached as it is counted now. (A run stopped
        # at a threshold that no longer holds goes on from its checkpoint.)
        if len(records) >= episodes or result.get('minutes_to_threshold') is not None:
            return result
    if report_only:
        return {'task': task, 'algorithm': algo, 'seed': seed, 'not_run': True, 'minutes_to_threshold': None,
                'episodes_done_so_far': len(read_records(run_dir))}
    command = bringup_command(out_dir, task, algo, seed, run_dir, [f'learner:episodes:={episodes}', *extra_params])
    env = graph_environment(domain_id)
    if STOPPING.is_set():
        raise KeyboardInterrupt('stopping')
    started, started_at = time.monotonic(), time.strftime('%Y-%m-%dT%H:%M:%S')
    with open(out_dir / f'{task}-{algo}-s{seed}.log', 'a') as log:
        process = subprocess.Popen(command, stdout=log, stderr=subprocess.STDOUT, env=env)
        with RUNNING_LOCK:
            RUNNING.add(process)
        stopped_early = False
        try:
            while process.poll() is None:
                time.sleep(POLL_S)
                if stop_at_threshold and minutes_to_threshold(read_records(run_dir), THRESHOLDS[task]) is not None:
                    process.send_signal(signal.SIGINT)     # the bringup stops the graph; the learner checkpoints
                    stopped_early = True
                    process.wait()
        finally:
            with RUNNING_LOCK:
                RUNNING.discard(process)
            # Every call's wall time, also a stopped one's: a run resumed across calls reports their sum.
            with open(run_dir / 'calls.jsonl', 'a') as calls:
                calls.write(json.dumps({'started': started_at, 'wall_minutes': round((time.monotonic() - started) / 60, 2),
                                        'episodes_at_end': len(read_records(run_dir))}) + '\n')
        if STOPPING.is_set():
            raise KeyboardInterrupt(f'{task}-{algo}-s{seed} was stopped')
    records = read_records(run_dir)
    calls = [json.loads(line) for line in (run_dir / 'calls.jsonl').read_text().splitlines() if line.strip()]
    result = {'task': task, 'algorithm': algo, 'seed': seed, 'exit_code': process.returncode,
              'episodes_asked': episodes, 'episodes': len(records), 'stopped_at_threshold': stopped_early,
              'wall_minutes': round(sum(c['wall_minutes'] for c in calls), 2), 'calls': len(calls),
              'practice_minutes': round(sum(r['steps'] for r in records) / 20.0 / 60.0, 2),
              'minutes_to_threshold': minutes_to_threshold(records, THRESHOLDS[task]),
              'threshold': THRESHOLDS[task], 'summary': run_summary(records, episode_length()),
              'returns': [round(r['return'], 4) for r in records],
              'reasons': [r['reason'] for r in records]}
    if process.returncode == 0 or stopped_early:
        result_path.write_text(json.dumps(result))
    return result


def plot_task(out_dir, task, seed, algos):
    """out_dir/<task>-s<seed>.png: the algorithms' full-length returns over minutes of practice against
    the threshold, each run's 3-episode mean where it first reaches it marked. None if no run has data."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    length = episode_length()
    runs = {algo: read_records(out_dir / f'{task}-{algo}-s{seed}') for algo in algos}
    runs = {algo: records for algo, records in runs.items() if records}
    if not runs:
        return None
    fig, ax = plt.subplots(figsize=(8, 4.5), dpi=100)
    for algo, records in runs.items():
        minutes = np.cumsum([r['steps'] for r in records]) / 20.0 / 60.0
        returns = np.array([full_length_return(r, length) for r in records])
        line, = ax.plot(minutes, returns, '.', alpha=0.45)
        if len(records) >= WINDOW:
            means = np.convolve(returns, np.ones(WINDOW) / WINDOW, mode='valid')
            ax.plot(minutes[WINDOW - 1:], means, '-', color=line.get_color(), lw=2, label=f'{algo} (mean of {WINDOW})')
        reached = minutes_to_threshold(records, THRESHOLDS[task], length=length)
        if reached is not None:
            ax.axvline(reached, color=line.get_color(), ls=':', lw=1)
    warmup_minutes = sum(r['steps'] for r in next(iter(runs.values())) if r.get('warmup')) / 20.0 / 60.0
    if warmup_minutes:
        ax.axvspan(0, warmup_minutes, color='0.9', label='random warm-up')
    ax.axhline(THRESHOLDS[task], color='k', ls='--', lw=1, label=f'threshold {THRESHOLDS[task]:g}')
    lows = [np.percentile([full_length_return(r, length) for r in records], 5) for records in runs.values()]
    ax.set_ylim(bottom=min(lows + [THRESHOLDS[task]]) - 0.1 * abs(THRESHOLDS[task]))   # a flip's charge off the chart
    ax.set_xlabel('practice (minutes at 20 Hz)')
    ax.set_ylabel('episode return (full length)')
    ax.set_title(f'RealAnt {task}, seed {seed}: dotted lines where each reaches the threshold')
    ax.grid(alpha=0.3)
    ax.legend(loc='lower right', fontsize='small')
    fig.tight_layout()
    path = out_dir / f'{task}-s{seed}.png'
    fig.savefig(path)
    plt.close(fig)
    return path


def _number(value):
    """3 significant figures with a typographic minus, as docs/BENCHMARKS.md writes them."""
    return '—' if value is None else f'{value:.3g}'.replace('-', '−')


def results_markdown(runs):
    """docs/BENCHMARKS.md's two results tables from the runs' results: one row per run, then per task and
    algorithm the seeds' minutes to the threshold and their median (over the seeds that reached it)."""
    rows = ['| task | algorithm | seed | episodes | practice (min) | warm-up mean return | learned, median '
            '(full-length returns) | learned, best | last 3, mean | minutes to threshold | action values beyond '
            '±0.95, learned episodes | how episodes ended |', '|' + '---|' * 12]
    finished = [r for r in runs if not r.get('not_run')]
    tasks = list(dict.fromkeys(r['task'] for r in finished))
    algos = list(dict.fromkeys(r['algorithm'] for r in finished))
    finished.sort(key=lambda r: (tasks.index(r['task']), algos.index(r['algorithm']), r['seed']))
    for r in finished:
        s = r['summary']
        reached = r['minutes_to_threshold']
        saturation = ('—' if s['learned_saturation_median'] is None else
                      f"median {100 * s['learned_saturation_median']:.0f} %, max {100 * s['learned_saturation_max']:.0f} %")
        rows.append('| ' + ' | '.join([
            r['task'], r['algorithm'], str(r['seed']),
            f"{s['warmup_episodes'] + s['learned_episodes']} ({s['warmup_episodes']} warm-up)",
            f"{r['practice_minutes']:.2f}", _number(s['warmup_mean_return']), _number(s['learned_median_return']),
            _number(s['learned_best_return']), _number(s['last3_mean_return']),
            f"**{reached:.2f}** ({_number(r['threshold'])})" if reached is not None else 'not reached',
            saturation, ', '.join(f'{reason} {n}' for reason, n in s['episode_ends'].items())]) + ' |')
    rows += ['', '| task | algorithm | seeds run | seeds reaching the threshold | minutes to threshold, by seed '
             '| median of those reaching it |', '|' + '---|' * 6]
    for task, algo in dict.fromkeys((r['task'], r['algorithm']) for r in finished):
        own = [r for r in finished if r['task'] == task and r['algorithm'] == algo]
        minutes = [r['minutes_to_threshold'] for r in own if r['minutes_to_threshold'] is not None]
        by_seed = ', '.join(f"s{r['seed']}: " + (f"{r['minutes_to_threshold']:.2f}" if r['minutes_to_threshold']
                                                   is not None else 'not reached') for r in own)
        rows.append(f'| {task} | {algo} | {len(own)} | {len(minutes)} | {by_seed} | '
                    + (f'**{np.median(minutes):.2f}**' if minutes else '—') + ' |')
    evaluated = [r for r in finished if r.get('evaluation', {}).get('episodes')]
    if evaluated:
        rows += ['', '| task | algorithm | seed | policy after (episodes) | evaluation episodes | mean return, '
                 'deterministic (full length) | worst | at the threshold? | how episodes ended |', '|' + '---|' * 9]
        for r in evaluated:
            e = r['evaluation']
            rows.append('| ' + ' | '.join([
                r['task'], r['algorithm'], str(r['seed']), str(e['after_training_episodes']), str(e['episodes']),
                f"**{_number(e['mean_return'])}**", _number(e['min_return']),
                'yes' if e['reaches_threshold'] else 'no',
                ', '.join(f'{reason} {n}' for reason, n in e['episode_ends'].items())]) + ' |')
    return '\n'.join(rows) + '\n'


def plot_seeds(out_dir, algo, tasks, seeds, target_minutes=10.0):
    """out_dir/<algo>-seeds.png: per task, each seed's 3-episode mean of full-length returns over minutes
    of practice, the threshold, and the real robot's 10-minute mark. None if no run has data."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    length = episode_length()
    runs = {(task, seed): read_records(out_dir / f'{task}-{algo}-s{seed}') for task in tasks for seed in seeds}
    if not any(runs.values()):
        return None
    fig, axes = plt.subplots(1, len(tasks), figsize=(5 * len(tasks), 4), dpi=100, squeeze=False)
    for ax, task in zip(axes[0], tasks):
        for seed in seeds:
            records = runs[(task, seed)]
            if len(records) < WINDOW:
                continue
            minutes = np.cumsum([r['steps'] for r in records]) / 20.0 / 60.0
            returns = np.array([full_length_return(r, length) for r in records])
            means = np.convolve(returns, np.ones(WINDOW) / WINDOW, mode='valid')
            reached = minutes_to_threshold(records, THRESHOLDS[task], length=length)
            ax.plot(minutes[WINDOW - 1:], means, '-', lw=1.5,
                    label=f'seed {seed}: ' + (f'{reached:.1f} min' if reached is not None
                                              else f'not reached in {len(records)} episodes'))
        ax.axhline(THRESHOLDS[task], color='k', ls='--', lw=1, label=f'threshold {THRESHOLDS[task]:g}')
        ax.axvline(target_minutes, color='tab:red', ls=':', lw=1, label=f'{target_minutes:g} min (real robot)')
        ax.set_title(f'{algo} on {task}')
        ax.set_xlabel('practice (minutes at 20 Hz)')
        ax.grid(alpha=0.3)
        ax.legend(loc='lower right', fontsize='small')
    axes[0][0].set_ylabel(f'mean of {WINDOW} full-length returns')
    fig.tight_layout()
    path = out_dir / f'{algo}-seeds.png'
    fig.savefig(path)
    plt.close(fig)
    return path


def stop_on_signal(signum, frame):
    raise KeyboardInterrupt(f'signal {signum}')


def stop_running_graphs():
    """Ctrl-C or SIGTERM: stop every graph (each run resumes from its checkpoint next time)."""
    STOPPING.set()
    with RUNNING_LOCK:
        processes = list(RUNNING)
    for process in processes:
        process.send_signal(signal.SIGINT)
    for process in processes:
        process.wait()


def run_all(configs, args):
    """Run the (task, algorithm, seed) configs, --jobs at a time; results in the configs' order."""
    base_domain = int(os.environ.get('ROS_DOMAIN_ID', '150'))
    free_domains = queue.Queue()
    for slot in range(args.jobs):
        free_domains.put(base_domain + slot)

    # Side by side, each learner gets its share of the cores: torch's default (a thread per core)
    # in every graph makes their threads wait on each other.
    params = list(args.param)
    if args.jobs > 1 and not any(p.startswith('learner:torch_threads:=') for p in params):
        params.append(f'learner:torch_threads:={max(1, (os.cpu_count() or 1) // args.jobs)}')

    def one(config):
        domain_id = free_domains.get()
        try:
            result = run_one(*config, args.episodes, args.out, params, not args.run_to_the_end, args.report,
                             domain_id=domain_id)
            finished = not result.get('not_run') and (result.get('minutes_to_threshold') is not None
                                                       or result.get('episodes', 0) >= args.episodes)
            if args.evaluate and finished and (args.out / f'{config[0]}-{config[1]}-s{config[2]}' /
                                               'checkpoints').is_dir():
                if args.report:      # report: what was evaluated so far, nothing run
                    path = args.out / f'{config[0]}-{config[1]}-s{config[2]}' / 'evaluation.jsonl'
                    if path.exists():
                        evaluate_run(result, args.out, min(args.evaluate, len(path.read_text().splitlines())),
                                     params, domain_id)
                else:
                    evaluate_run(result, args.out, args.evaluate, params, domain_id)
            return result
        finally:
            free_domains.put(domain_id)

    results = {}
    with concurrent.futures.ThreadPoolExecutor(max_workers=args.jobs) as pool:
        futures = {pool.submit(one, config): config for config in configs}
        try:
            for future in tqdm(concurrent.futures.as_completed(futures), total=len(futures), desc='runs', unit='run'):
                results[futures[future]] = future.result()
        except KeyboardInterrupt:
            for future in futures:
                future.cancel()
            stop_running_graphs()
            raise
    return [results[config] for config in configs]


def main():
    # SIGINT and SIGTERM end the script and the graph it runs, also when it was started in the
    # background (where SIGINT is ignored by default).
    signal.signal(signal.SIGINT, stop_on_signal)
    signal.signal(signal.SIGTERM, stop_on_signal)
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--tasks', nargs='+', default=['stand', 'turn', 'walk'])
    parser.add_argument('--algos', nargs='+', default=['redq', 'td3', 'sac'])
    parser.add_argument('--seeds', nargs='+', type=int, default=[0, 1, 2])
    parser.add_argument('--episodes', type=int, default=60)
    parser.add_argument('--out', type=Path, default=ROOT / 'bench/out/learning')
    parser.add_argument('--param', action='append', default=[], help='extra bringup --param for every run')
    parser.add_argument('--run-to-the-end', action='store_true',
                        help='keep training after the threshold is reached (default: stop the run there)')
    parser.add_argument('--report', action='store_true',
                        help='run nothing: report the runs finished so far under --out (the others as not_run)')
    parser.add_argument('--evaluate', type=int, default=0, metavar='N',
                        help="after each finished run, N episodes of its last checkpoint's policy without "
                             'exploration (learner evaluate); reused once made')
    parser.add_argument('--jobs', type=int, default=1,
                        help='runs at once, each on its own ROS_DOMAIN_ID (about 2 cores per run)')
    args = parser.parse_args()
    if args.jobs < 1:
        parser.error('--jobs must be at least 1')
    args.out.mkdir(parents=True, exist_ok=True)
    os.environ.setdefault('ROS_DOMAIN_ID', '150')   # outside the tests' 1-101
    configs = [(t, a, s) for s in args.seeds for a in args.algos for t in args.tasks]
    try:
        runs = run_all(configs, args)
    except KeyboardInterrupt as stop:
        raise SystemExit(f'learning bench stopped ({stop}); the graphs are stopped and each run resumes '
                         f'from its checkpoint on the next call') from None
    summary = {}
    for task in args.tasks:
        for algo in args.algos:
            reached = [r['minutes_to_threshold'] for r in runs
                       if r['task'] == task and r['algorithm'] == algo and not r.get('not_run')]
            summary[f'{task}/{algo}'] = {
                'seeds_reaching_threshold': sum(m is not None for m in reached), 'seeds': len(reached),
                'median_minutes_to_threshold': float(np.median([m for m in reached if m is not None]))
                if any(m is not None for m in reached) else None}
    plots = [plot_task(args.out, task, seed, args.algos) for task in args.tasks for seed in args.seeds]
    plots += [plot_seeds(args.out, algo, args.tasks, args.seeds) for algo in args.algos]
    tables = args.out / 'results.md'      # the tables docs/BENCHMARKS.md shows, from the runs' results
    tables.write_text(results_markdown(runs))
    print(json.dumps({'bench': 'learning', 'date': time.strftime('%Y-%m-%d'), 'machine': platform.node(),
                      'cpus': os.cpu_count(), 'episodes_per_run': args.episodes, 'window': WINDOW,
                      'summary': summary, 'plots': [str(p) for p in plots if p], 'tables': str(tables),
                      'runs': runs}))


if __name__ == '__main__':
    main()
