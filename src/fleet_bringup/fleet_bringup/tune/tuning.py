"""``fleet tune``: GA (or scipy DE) tuning of the FSMC and PD gains or of the formation field.

Controller genes only (the default of a single-vehicle scenario): the cost of a
candidate is the leader's IAE over the scenario's mission (Eq. 12), and a whole
population is simulated at once by :func:`candidate_costs` (numpy arrays with one row
per candidate). Any formation gene (the default of a formation scenario:
``FORMATION_GENES``): each candidate flies the whole fleet offline and costs
:func:`metrics.formation_cost` (distance-error IAE plus ringing and closest-pair
penalties); controller genes in the same set then change the inner loop of every
vehicle. Populations are split over ``--workers`` processes. A candidate that diverges
or goes non-finite gets ``DIVERGED_COST`` and never stops the run.
"""
from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import math
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
import yaml

from fleet_bringup.analysis.metrics import formation_cost, run_metrics
from fleet_bringup.scenario import Scenario, load_scenario
from fleet_bringup.sim.offline import build_planner, leader_references, run_ticks, simulate, tick_times
from fleet_common.validation import ConfigError, require_mapping
from fsmc_controller import ga
from fsmc_controller.config import FsmcGains
from fsmc_controller.fsmc import FsmcController
from fsmc_dynamics.model import Quadrotor, initial_state

DIVERGED_COST = 1e6
FSMC_GENES = {f.name for f in FsmcGains.__dataclass_fields__.values()} - {'eps'}
PD_GENES = {'kp_x', 'kd_x', 'kp_y', 'kd_y'}
FORMATION_GENES = {  # name: (lower, upper), the field's gains and limits
    'k_a': (0.5, 10.0), 'k_r': (0.5, 20.0), 'max_speed': (0.5, 3.0), 'tracking_integral': (0.2, 5.0),
}
FORMATION_NUMBERS = {'k_a', 'k_r', 'damping', 'max_speed', 'max_acceleration', 'tracking_integral',
                     'heading_weight', 'sensing_range'}


def candidate_costs(scenario: Scenario, gene_names: list[str], population: np.ndarray,
                    fixed: dict[str, float] | None = None) -> np.ndarray:
    """IAE of each row of ``population`` flying the scenario's leader mission.

    One compiled loop (:func:`fleet_bringup.sim.offline.simulate_ticks`, the offline
    simulator's own) flies every candidate, odometry round trip included, so each cost
    equals the IAE of a single offline run with those gains. A candidate that leaves the
    track for good (``metrics.left_the_envelope``: 10 m off its reference, upside down,
    or numerically gone) is parked at its start and costs ``DIVERGED_COST``.
    """
    population = np.atleast_2d(population)
    count = population.shape[0]
    genes = {name: population[:, i].copy() for i, name in enumerate(gene_names)}
    config = scenario.controller.with_gains(**genes, **(fixed or {}))
    controller = FsmcController(scenario.model, config, batch=count)
    leader = scenario.leader
    start = initial_state(leader.initial_position, leader.initial_yaw)
    vehicles = Quadrotor(scenario.model, np.tile(start, (count, 1)), [leader.perturbation] * count)
    clock = scenario.clock
    ticks = clock.ticks_for(scenario.duration)
    times = tick_times(clock, ticks)
    references = leader_references(scenario, build_planner(scenario), start, ticks)[None]
    iae = np.zeros(count)
    diverged = np.zeros(count, dtype=bool)
    run_ticks(vehicles, controller, times, clock.sample_time, 0, ticks, references, iae,
              park=True, starts=vehicles.state.copy(), diverged=diverged)
    iae = np.where(diverged | ~np.isfinite(iae), DIVERGED_COST, iae)
    return np.minimum(iae, DIVERGED_COST)


def formation_candidate_costs(scenario: Scenario, gene_names: list[str], population: np.ndarray,
                              fixed: dict[str, float] | None = None) -> np.ndarray:
    """:func:`metrics.formation_cost` of each row of ``population``: the whole fleet flown
    offline with the row's formation keys and controller gains (``simulate``, as ``fleet
    sim`` flies it)."""
    costs = []
    for row in np.atleast_2d(population):
        values = {**dict(zip(gene_names, row.tolist())), **(fixed or {})}
        formation = {k: v for k, v in values.items() if k in FORMATION_NUMBERS}
        gains = {k: v for k, v in values.items() if k not in FORMATION_NUMBERS}
        candidate = dataclasses.replace(scenario, formation=dataclasses.replace(scenario.formation, **formation),
                                        controller=scenario.controller.with_gains(**gains) if gains
                                        else scenario.controller)
        metrics = run_metrics(simulate(candidate), candidate)
        lost = any(f['diverged'] for f in metrics['followers'].values()) or metrics['leader']['diverged']
        cost = DIVERGED_COST if lost else formation_cost(metrics)
        costs.append(min(cost, DIVERGED_COST) if math.isfinite(cost) else DIVERGED_COST)
    return np.array(costs)


def tunes_formation(names) -> bool:
    return any(name in FORMATION_NUMBERS for name in names)


def _chunk_costs(job) -> np.ndarray:
    scenario_name, duration, params, overrides, names, rows, fixed = job
    costs = formation_candidate_costs if tunes_formation([*names, *fixed]) else candidate_costs
    return costs(load_scenario(scenario_name, duration, params, overrides), names, rows, fixed)


class Evaluator:
    """Evaluates a population, split in ``workers`` chunks over processes."""

    def __init__(self, scenario_name: str, duration: float | None, params: str | None, names: list[str],
                 fixed: dict[str, float], workers: int, overrides: dict | None = None) -> None:
        self.job = (scenario_name, duration, params, overrides, names, fixed)
        self.workers = max(1, workers)
        self.pool = ProcessPoolExecutor(self.workers) if self.workers > 1 else None

    def __call__(self, population: np.ndarray) -> np.ndarray:
        name, duration, params, overrides, names, fixed = self.job
        chunks = np.array_split(population, min(self.workers, population.shape[0]))
        jobs = [(name, duration, params, overrides, names, chunk, fixed) for chunk in chunks if chunk.size]
        if self.pool is None:
            return np.concatenate([_chunk_costs(job) for job in jobs])
        return np.concatenate(list(self.pool.map(_chunk_costs, jobs)))

    def close(self) -> None:
        if self.pool is not None:
            self.pool.shutdown()


def load_tuning(path: str | None, scenario: Scenario | None = None
                ) -> tuple[dict[str, tuple[float, float]], dict[str, float]]:
    """Genes with bounds and fixed values. By default a formation scenario tunes
    ``FORMATION_GENES``, any other the paper's 13 genes with k = (2, 5, 5, 10)."""
    if path is None:
        if scenario is not None and scenario.followers and scenario.formation is not None:
            return dict(FORMATION_GENES), {}
        return dict(ga.PAPER_GENES), dict(ga.PAPER_FIXED)
    spec = require_mapping('tuning', yaml.safe_load(Path(path).read_text()) or {}, ('genes', 'fixed'))
    genes = {}
    for name, bounds in (spec.get('genes') or {}).items():
        if name not in FSMC_GENES | PD_GENES | FORMATION_NUMBERS:
            raise ConfigError(f'tuning.genes.{name}: not a controller gain or a formation number')
        if not isinstance(bounds, list) or len(bounds) != 2:
            raise ConfigError(f'tuning.genes.{name}: expected [lower, upper], got {bounds!r}')
        genes[name] = (float(bounds[0]), float(bounds[1]))
    if not genes:
        raise ConfigError('tuning.genes: at least one gene is required')
    if tunes_formation([*genes, *(spec.get('fixed') or {})]) and (
            scenario is None or not scenario.followers or scenario.formation is None):
        raise ConfigError('tuning.genes: formation numbers need a scenario with followers and a formation')
    return genes, {k: float(v) for k, v in (spec.get('fixed') or {}).items()}


def params_document(names: list[str], values: np.ndarray, fixed: dict[str, float], meta: dict) -> dict:
    """The params YAML that ``--params`` reads: controller gains and formation numbers."""
    fsmc, pd, formation = {}, {}, {}
    for name, value in [*zip(names, values.tolist()), *fixed.items()]:
        target = fsmc if name in FSMC_GENES else (formation if name in FORMATION_NUMBERS else pd)
        target[name] = float(value)
    document = {'controller': {key: part for key, part in (('fsmc', fsmc), ('pd', pd)) if part}}
    if formation:
        document['formation'] = formation
    return {**{k: v for k, v in document.items() if v}, 'meta': meta}


def save_checkpoint(path: Path, state: ga.GaState, names: list[str]) -> None:
    np.savez(path, population=state.population, costs=state.costs if state.costs is not None else np.array([]),
             meta=np.array(json.dumps({'generation': state.generation, 'rng_state': state.rng_state,
                                       'history': state.history, 'evaluations': state.evaluations,
                                       'names': names})))


def load_checkpoint(path: Path) -> tuple[ga.GaState, list[str]]:
    with np.load(path) as data:
        meta = json.loads(str(data['meta']))
        costs = data['costs'] if data['costs'].size else None
        state = ga.GaState(meta['generation'], data['population'], costs, meta['rng_state'], meta['history'],
                           meta['evaluations'])
    return state, meta['names']


def run_ga(args, scenario: Scenario, names, lower, upper, fixed, evaluator, out: Path) -> tuple[np.ndarray, float, int]:
    from tqdm import tqdm
    config = ga.GaConfig(population=args.population, generations=args.generations, seed=args.seed)
    checkpoint = out / 'checkpoint.npz'
    if args.resume:
        state, saved_names = load_checkpoint(Path(args.resume) / 'checkpoint.npz')
        if saved_names != names:
            raise ConfigError(f'--resume: checkpoint genes {saved_names} differ from {names}')
    else:
        state = ga.initial_state(config, lower, upper)
    bar = tqdm(total=config.generations, initial=len(state.history), unit='gen', file=sys.stderr,
               disable=args.quiet)
    while True:
        if state.costs is None:
            state = ga.evaluate(state, evaluator)
            save_checkpoint(checkpoint, state, names)
            last = state.history[-1]
            bar.set_postfix_str(f"best {last['best_cost']:.4g} mean {last['mean_cost']:.4g}")
            bar.update(1)
        if len(state.history) >= config.generations:
            break
        state = ga.next_generation(state, config, lower, upper)
    bar.close()
    best, cost = ga.best_of(state)
    _write_history(out, state.history)
    return best, cost, state.evaluations


def run_de(args, scenario: Scenario, names, lower, upper, fixed, evaluator, out: Path) -> tuple[np.ndarray, float, int]:
    from scipy.optimize import differential_evolution
    n = len(names)
    multiplier = max(1, round(args.population / n))
    iterations = max(1, round(args.population * args.generations / (multiplier * n)) - 1)
    history: list[dict[str, float]] = []
    evaluations = [0]

    def vectorised(x: np.ndarray) -> np.ndarray:
        costs = evaluator(x.T)
        evaluations[0] += costs.size
        history.append({'generation': len(history), 'best_cost': float(costs.min()),
                        'mean_cost': float(costs.mean()), 'evaluations': evaluations[0]})
        return costs

    result = differential_evolution(vectorised, list(zip(lower, upper)), popsize=multiplier, maxiter=iterations,
                                    seed=args.seed, polish=False, vectorized=True, updating='deferred', tol=0.0)
    _write_history(out, history)
    return result.x, float(result.fun), evaluations[0]


def _write_history(out: Path, history: list[dict[str, float]]) -> None:
    with open(out / 'history.csv', 'w', newline='') as handle:
        writer = csv.DictWriter(handle, fieldnames=['generation', 'best_cost', 'mean_cost', 'evaluations'])
        writer.writeheader()
        writer.writerows(history)
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(7, 4))
    ax.semilogy([h['generation'] for h in history], [h['best_cost'] for h in history], 'o-', label='best')
    ax.semilogy([h['generation'] for h in history], [min(h['mean_cost'], DIVERGED_COST) for h in history],
                '.--', label='mean')
    ax.set_xlabel('generation')
    ax.set_ylabel('cost: IAE (Eq. 12) or formation cost')
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / 'convergence.png', dpi=110)
    plt.close(fig)


def cmd_tune(args: argparse.Namespace) -> int:
    scenario = load_scenario(args.scenario, args.duration, args.params)
    genes, fixed = load_tuning(args.tuning, scenario)
    names = list(genes)
    lower = np.array([genes[n][0] for n in names])
    upper = np.array([genes[n][1] for n in names])
    ga.check_bounds(lower, upper)
    ga.GaConfig(population=args.population, generations=args.generations, seed=args.seed)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    evaluator = Evaluator(args.scenario, args.duration, args.params, names, fixed, args.workers)
    started = time.perf_counter()
    try:
        runner = run_de if args.optimizer == 'de' else run_ga
        best, cost, evaluations = runner(args, scenario, names, lower, upper, fixed, evaluator, out)
    finally:
        evaluator.close()
    wall = time.perf_counter() - started
    cost_name = 'best_formation_cost' if tunes_formation([*names, *fixed]) else 'best_iae'
    meta = {'scenario': scenario.name, 'optimizer': args.optimizer, cost_name: cost, 'evaluations': evaluations,
            'wall_time_s': wall, 'population': args.population, 'generations': args.generations, 'seed': args.seed,
            'sample_time': scenario.sample_time, 'duration': scenario.duration,
            'bounds': {n: [float(lower[i]), float(upper[i])] for i, n in enumerate(names)}}
    (out / 'best_params.yaml').write_text(yaml.safe_dump(params_document(names, best, fixed, meta), sort_keys=False))
    print(json.dumps({cost_name: cost, 'evaluations': evaluations, 'wall_time_s': round(wall, 2)}))
    print(f'best gains in {out}/best_params.yaml')
    return 0


def add_tune_parser(sub) -> None:
    tune = sub.add_parser('tune', help='tune the FSMC + PD gains (cost IAE) or the formation field '
                                       '(formation cost) with a GA or DE')
    tune.add_argument('scenario')
    tune.add_argument('--population', type=int, default=200)
    tune.add_argument('--generations', type=int, default=50)
    tune.add_argument('--seed', type=int, default=0)
    tune.add_argument('--workers', type=int, default=2, help='processes evaluating the population')
    tune.add_argument('--out', default='runs/tune')
    tune.add_argument('--resume', help='directory of an interrupted run (its checkpoint.npz)')
    tune.add_argument('--optimizer', choices=('ga', 'de'), default='ga')
    tune.add_argument('--tuning', help='YAML with genes: {name: [lower, upper]} and fixed: {name: value}')
    tune.add_argument('--duration', type=float, help='override the scenario duration [s]')
    tune.add_argument('--params', help='start from these controller params')
    tune.add_argument('--quiet', action='store_true')
    tune.set_defaults(func=cmd_tune)
