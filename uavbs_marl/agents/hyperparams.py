"""The hyperparameters of the torch learners: one dataclass each, every field with its check and
what it does.

They live apart from their learners (dqn.py, value_decomposition.py, ppo.py) because loading any
config reads every learner's table, and the learners' modules import torch: 1.7 s of start-up here
that a table's run, a sweep's driver, the report and the docs would pay for nothing. The registry
imports these, and a torch learner's module only when one is built.
"""

from __future__ import annotations

from dataclasses import dataclass

from ..validation import boolean, float_in, int_in, one_of, param, text

# --------------------------------------------------------------------------------------------------
# The DQN (agents/dqn.py): the paper's Q-net, Sections IV-B and V-B


@dataclass
class DQNConfig:
    episodes: int = param(27_000, int_in(1, 10**9), "training episodes (paper: 27,000); the length the schedules decay over")
    hidden: int = param(100, int_in(1, 4096), "neurons in each of the two hidden layers (paper: 100)")
    gamma: float = param(0.99, float_in(0.0, 1.0), "discount factor (paper: 0.99)")
    epsilon_decay: float = param(14.0, float_in(0.0, 1000.0), "lambda of epsilon = exp(-lambda * episode / episodes) (paper: 14)")
    lr_start: float = param(0.005, float_in(0.0, 1.0, lo_open=True), "Adam step size at the first episode (paper: 0.005)")
    lr_end: float = param(0.00005, float_in(0.0, 1.0, lo_open=True), "Adam step size at the last episode (paper: 0.00005)")
    lr_decay: float = param(5.0, float_in(0.0, 1000.0), "lambda of the exponential step-size decay (paper: 5)")
    n_envs: int = param(
        20, int_in(1, 65536),
        "episodes collected in parallel on the batched world; train(n) runs n rounded up to a multiple of "
        "this. More environments are faster per episode but update less often per transition")
    replay_size: int = param(
        50_000, int_in(1, 10**8),
        "replay memory in transitions (one per environment and step); 50,000 holds the last 1,000 "
        "episodes of T = 50. Scale it with the flight time T (the city30 configs: 116,000 for T = 116)")
    batch_size: int = param(
        128, int_in(1, 65536),
        "transitions per gradient step (per network)")
    learning_starts: int = param(
        1_000, int_in(0, 10**8),
        "transitions in memory before the first gradient step (1,000: 50 batched steps of 20 envs)")
    train_every: int = param(1, int_in(1, 10**6), "batched env steps between gradient updates (1: one update per batched step)")
    gradient_steps: int = param(1, int_in(1, 10**6), "gradient steps at each update")
    target_every: int = param(
        500, int_in(1, 10**8),
        "gradient steps between copies into the target network (Mnih et al. 2015's hard update); 500 "
        "steps are 200 episodes of T = 50 at n_envs = 20. Scale it with T, as replay_size (city30: 1,160)")
    double_dqn: bool = param(
        False, boolean(),
        "Double DQN target (van Hasselt et al., 2016): the online network picks the next action, the "
        "target network values it; false: the plain DQN target")
    loss: str = param(
        "huber", one_of("huber", "mse"),
        "TD loss: huber (smooth L1 with delta 1, Mnih et al.'s error clipping, so that a large TD error "
        "cannot blow up a step) or mse")
    share_parameters: bool = param(False, boolean(), "one network for all UAVs (else one per UAV, each learning from its own reward)")
    torch_threads: int = param(
        1, int_in(0, 1024),
        "torch threads, set by torch.set_num_threads at construction (process-wide; 0: leave as is). "
        "Keep it fixed for bit-identical runs")


# --------------------------------------------------------------------------------------------------
# Value decomposition (agents/value_decomposition.py): the DQN's, trained through a mix of the UAVs' values


@dataclass
class VDNConfig(DQNConfig):
    """The DQN's hyperparameters (the paper's Q-net, schedules and replay), trained on Q_tot = sum_n Q_n."""

    share_parameters: bool = param(
        False, boolean(),
        "one network for all UAVs (else one per UAV); either way trained through Q_tot on the team reward")


@dataclass
class QMIXConfig(VDNConfig):
    """VDN's hyperparameters plus the size of the monotonic mixer (defaults as in pymarl's QMIX)."""

    mixing_embed: int = param(
        32, int_in(1, 4096),
        "units of the mixer's hidden layer: Q_tot = w2 . elu(W1 q + b1) + V(s)")
    hypernet_hidden: int = param(
        64, int_in(0, 4096),
        "hidden units of the hypernetworks that make W1 and w2 from the state (two layers); 0: one linear layer each")


# --------------------------------------------------------------------------------------------------
# PPO (agents/ppo.py): IPPO and MAPPO


@dataclass
class PPOConfig:
    episodes: int = param(
        100_000, int_in(1, 10**9),
        "training episodes (all UAVs together); the length the step size and entropy schedules fall over "
        "(100,000 episodes of T = 50 are 5 million env steps)")
    n_envs: int = param(
        512, int_in(1, 65536),
        "episodes per rollout on the batched world, one update's data (train(n) rounds n up to a multiple "
        "of this)")
    hidden: int = param(64, int_in(1, 4096), "units of each of the two hidden layers of the actor and of the critic")
    activation: str = param(
        "tanh", one_of("tanh", "relu"),
        "the hidden layers' nonlinearity: tanh (CleanRL's and Andrychowicz et al. 2021's choice for PPO) or relu "
        "(MAPPO's reference code; cheaper on a CPU)")
    fast_tanh: bool = param(
        True, boolean(),
        "compute tanh as 2 sigmoid(2x) - 1, the same function to 2e-7 and faster on a CPU than torch.tanh; "
        "false: torch.tanh",
        before=False)
    gamma: float = param(0.99, float_in(0.0, 1.0), "discount factor")
    gae_lambda: float = param(
        0.95, float_in(0.0, 1.0),
        "GAE's lambda (Schulman et al. 2016): 0 trusts the critic, 1 the sampled returns")
    clip: float = param(0.2, float_in(0.0, 10.0, lo_open=True), "clip range of the probability ratio")
    value_clip: float = param(
        0.2, float_in(0.0, 1000.0),
        "clip range of the value update, in normalised return units (0: no value clipping)")
    normalise_values: bool = param(
        True, boolean(),
        "the critic predicts returns standardised by their running mean and variance (MAPPO's ValueNorm)")
    epochs: int = param(4, int_in(1, 1000), "passes over each rollout")
    minibatches: int = param(4, int_in(1, 65536), "minibatches per pass, of n_envs x T x N / minibatches UAV steps each")
    lr_start: float = param(0.001, float_in(0.0, 1.0, lo_open=True), "Adam step size at the first episode")
    lr_end: float = param(0.0001, float_in(0.0, 1.0, lo_open=True), "Adam step size at the last episode (linear in between)")
    entropy_start: float = param(
        0.05, float_in(0.0, 10.0),
        "entropy bonus coefficient at the first episode, falling linearly to entropy_end (a fleet needs more "
        "than the usual 0.01 to try every direction: docs/studies/ppo_settings.md)")
    entropy_end: float = param(0.0, float_in(0.0, 10.0), "entropy coefficient at the last episode (linear in between): the policy may settle")
    value_coef: float = param(0.5, float_in(0.0, 100.0), "weight of the value loss in the total loss (one optimiser for actor and critic)")
    max_grad_norm: float = param(0.5, float_in(0.0, 1e6), "clip the gradient's global norm to this (0: no clipping)")
    share_parameters: bool = param(
        True, boolean(),
        "one actor and one critic for all UAVs, with a one-hot UAV id in their input; false: one of each per UAV")
    update_chunk: int = param(
        8192, int_in(0, 10**9),
        "rows (UAV steps, over all networks) per forward and backward pass of an update: a minibatch's gradient is "
        "summed over chunks of this size, the same gradient up to float rounding, so that a chunk's activations "
        "stay in the CPU's caches. 0: the whole minibatch at once", before=0)
    torch_threads: int = param(
        1, int_in(0, 1024),
        "torch threads, set by torch.set_num_threads at construction (process-wide; 0: leave as is)")
    init_from: str = param(
        "", text(1000),
        "warm start: the directory of a finished bc or dagger run whose actor this one starts from (the same map "
        "shape, N, observation and network; docs/experts.md), its critic regressed on that actor's own returns "
        "first. Empty: a fresh actor")
    init_critic_rollouts: int = param(
        4, int_in(0, 1000),
        "with init_from: rollouts of the warm actor whose discounted returns (this config's gamma, rewards and "
        "penalties) the critic is regressed on before the first update, epochs x minibatches steps each (0: the "
        "critic starts fresh)")


@dataclass
class IPPOConfig(PPOConfig):
    """IPPO: each UAV's critic sees its own observation."""


@dataclass
class MAPPOConfig(PPOConfig):
    """MAPPO: the critic sees the global state."""

    critic_heads: bool = param(
        False, boolean(),
        "the critic reads each environment's global state once and outputs one value per UAV (N heads), "
        "instead of once per UAV with its id: the same inputs, N times fewer critic rows (an update's "
        "minibatches then hold whole env steps, all UAVs of one step together)")


# --------------------------------------------------------------------------------------------------
# Learning from the expert (agents/imitation.py): behaviour cloning and DAgger


@dataclass
class BCConfig:
    episodes: int = param(
        2048, int_in(1, 10**9),
        "training episodes: flights collected (by the expert, perturbed) and labelled; train(n) rounds n up to a "
        "multiple of n_envs. Each round of n_envs episodes is followed by gradient_steps steps on the aggregate")
    n_envs: int = param(64, int_in(1, 65536), "episodes per round, flown side by side on the batched world")
    hidden: int = param(64, int_in(1, 4096), "units of each of the two hidden layers (PPO's actor's, so that PPO can start from it)")
    activation: str = param("tanh", one_of("tanh", "relu"), "the hidden layers' nonlinearity (PPO's actor's)")
    fast_tanh: bool = param(True, boolean(), "tanh computed as 2 sigmoid(2x) - 1 (PPO's actor's)")
    share_parameters: bool = param(True, boolean(), "one network for all UAVs with a one-hot UAV id (else one per UAV)")
    lr: float = param(0.001, float_in(0.0, 1.0, lo_open=True), "Adam step size")
    batch_size: int = param(256, int_in(1, 1 << 20), "env steps per gradient step, drawn uniformly from the aggregate")
    gradient_steps: int = param(
        100, int_in(0, 10**6),
        "gradient steps after each round: 100 steps of 256 = 25,600 draws, about 8 passes over a round of 64 "
        "episodes of T = 50")
    aggregate_size: int = param(
        50_000, int_in(1, 10**8),
        "env steps kept in the aggregate (the oldest dropped beyond it), saved in the checkpoint: a map "
        "observation of 15 x 15 is 2.7 kB a step in float16, so 50,000 steps are 135 MB")
    perturb: float = param(
        0.2, float_in(0.0, 1.0),
        "probability that a UAV's move is a uniformly random allowed move instead of the flying policy's: the "
        "states off the expert's flights are visited, and labelled, too (coverage)")
    torch_threads: int = param(1, int_in(0, 1024), "torch.set_num_threads at construction (0: leave as is)")
    set_weight: float = param(
        1.0, float_in(0.0),
        "weight of the optimal-set loss, -log sum_{a optimal} pi(a | o) (where moves tie, any optimal move is right); "
        "set_weight or regret_weight must be positive")
    regret_weight: float = param(
        0.0, float_in(0.0),
        "weight of the expected-regret loss, sum_a pi(a | o) regret(a) (cost-sensitive, AggreVaTe-style): the "
        "expert's Q shortfall of each move in steps of the optimum's mean reward (references.experts; N = 2: "
        "unit costs off the optimal set). Near-ties cost next to nothing, the moves that lose much cost much")
    tolerance: float = param(
        0.0, float_in(0.0),
        "the optimal set of the set loss takes in every move whose regret is at most this (in steps of the "
        "optimum's mean reward; 0: the expert's exact ties)")
    rate_sharpen: float = param(
        1.0, float_in(1.0),
        "map views: the rates channel (a cell's rate over the map's best cell's, in [0, 1]) is raised to this "
        "power in the network's input, so that the best cells stand out of a flat map (1: as the world gives it)")

@dataclass
class DAggerConfig(BCConfig):
    """BC's settings, the flights flown by the learner itself, mixed with the expert (Ross et al. 2011)."""

    beta_start: float = param(
        1.0, float_in(0.0, 1.0),
        "share of the moves the expert makes in the first round (1: the first round is behaviour cloning)")
    beta_decay: float = param(
        0.5, float_in(0.0, 1.0),
        "beta falls by this factor each round (beta_i = beta_start beta_decay^i): after 7 rounds the learner flies "
        "99 % of the moves")
    perturb: float = param(0.05, float_in(0.0, 1.0), "probability of a uniformly random allowed move (as BC's)")
