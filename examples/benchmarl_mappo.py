"""BenchMARL's MAPPO on uavbs_v0 (N = 2), through BenchMARL's own Experiment and the task of
`uavbs_marl.integrations.benchmarl` (TorchRL's PettingZooWrapper over the unchanged ParallelEnv).
The trained policy, deterministic, is flown on our world as our learners are, against random moves.
Runs in BenchMARL's own venv: `make setup-benchmarl`, then

    .venv-benchmarl/bin/python examples/benchmarl_mappo.py [--quick] [--frames 60000]
"""

import argparse
import tempfile

from benchmarl.algorithms import MappoConfig
from benchmarl.experiment import Experiment, ExperimentConfig
from benchmarl.models.mlp import MlpConfig

from uavbs_marl import Scenario
from uavbs_marl.config import config_from_dict
from uavbs_marl.envs.rollout import random_policy, rollout
from uavbs_marl.integrations.benchmarl import UavbsTask, batch_plan, task_config, world_policy

p = argparse.ArgumentParser()
p.add_argument("--quick", action="store_true", help="a few thousand frames: under a minute")
p.add_argument("--frames", type=int, default=60_000, help="environment steps to train for")
args = p.parse_args()
frames = 2_000 if args.quick else args.frames

scenario = Scenario.random(6, 6, 3, 1, seed=0).with_n_uavs(2)  # T = 20
cfg = config_from_dict({"scenario": scenario.to_dict()})
experiment_config = ExperimentConfig.get_from_yaml()
for key, value in batch_plan(frames, "mappo", quick=args.quick).items():  # BenchMARL's defaults, sized to the budget
    setattr(experiment_config, key, value)  # (and lr 1e-3: BenchMARL's 5e-5 learns too slowly for a budget this small)
experiment_config.loggers = []
experiment_config.checkpoint_at_end = False
experiment_config.save_folder = tempfile.mkdtemp(prefix="benchmarl_")  # BenchMARL writes its config there
experiment = Experiment(task=UavbsTask.UAVBS_V0.get_task(config=task_config(cfg)), algorithm_config=MappoConfig.get_from_yaml(),
                        model_config=MlpConfig.get_from_yaml(), seed=0, config=experiment_config)
experiment.run()

random = rollout(scenario, random_policy(0), 2000, expected=True).mean_sum_rate.mean()
learned = rollout(scenario, world_policy(experiment, observe_others=False), 1, expected=True).mean_sum_rate[0]
print(f"mean sum rate, random moves:   {random:.4f}")
print(f"mean sum rate, learned policy: {learned:.4f}")
print(f"learned beats random: {learned > random}")
