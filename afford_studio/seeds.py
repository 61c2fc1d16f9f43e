"""The named seeds and salts on which the project's random streams, and their disjointness, depend.

Every episode's initial state is drawn from one integer *noise seed*. Two families of noise seeds exist:

* demonstrations: attempt ``a`` of a collection with seed ``s`` uses ``demo_noise_seed(s, a)`` =
  ``s * DEMO_SEED_STRIDE + a`` (``afford_studio.data.collect``);
* evaluation: episode ``i`` of an evaluation uses ``eval_noise_seed(base, i)`` = ``base + i`` with the
  default ``base = EVAL_SEED`` (``afford-studio eval``, ``eval-suite``, ``spatial-map``).

Disjointness (so evaluation never replays a training demo's initial state): demo seeds of collection seed
``s`` fill ``[s * 1_000_003, s * 1_000_003 + A)`` for ``A`` attempts, evaluation seeds fill
``[500_000, 500_000 + E)`` for ``E`` episodes. For every collection seed ``s >= 0`` the two never meet as
long as ``A <= 500_000`` (collection seed 0 stops below 500_000) and ``E <= 500_003`` (evaluation stops
below 1_000_003, where collection seed 1 begins): ``families_disjoint`` states the bound, the tests check
it. Collections of 300 episodes and evaluations of 1000 positions are three orders of magnitude inside.
The stride is prime so that collection seeds never share a residue pattern with small episode counters.

Within one episode, ``TaskEnv.reset(seed)`` splits the noise seed into two independent streams by salting
it: ``numpy.random.default_rng([seed, INITIAL_STATE_SALT])`` draws the object and robot noise, and
``default_rng([seed, OBSERVATION_SALT])`` the point-cloud sampling. Salts differ, so the two seed
sequences differ for every pair of seeds (numpy hashes the whole list); a third, ``INITIAL_OPENING_SALT``,
draws how far the part starts open for tasks that start it open; the observation stream can change
(e.g. a different number of points) without moving any initial state.

Training draws each optimizer step's noise and each epoch's batch order from ``train_step_seed``.
"""

from __future__ import annotations

EVAL_SEED = 500_000
"""Noise seed of evaluation episode 0 (episode i uses EVAL_SEED + i)."""

EVAL_SET_SEEDS = {"dev": 600_000, "test": 700_000}
"""Noise seed of episode 0 of the closed-loop seed sets (``eval --set`` / ``eval-suite --set``): tune policies on
"dev", report on "test". Both lie inside the evaluation window [500_000, 1_000_003) and leave 100_000 episodes
each (``families_disjoint``); their objects are ``assets.splits.benchmark_instances`` of the same set."""
ROBUST_SET_SEEDS = {"dev": 1_700_000, "test": 2_700_000}
"""Noise seed of scene 0 of the part-choice robustness benchmark (``transfer-bench --robustness``): placement k,
object i, pose j uses base + 10_000 k + 10 i + j. Apart from the main transfer benchmark's ranges
(1_000_000 / 2_000_000 + under 100_000) and from the evaluation window."""
ROBUST_WORKSPACE_SALT = 31337
"""Salt of the robustness benchmark's workspace offsets (``default_rng([noise_seed, salt])``), independent of the
noise level's own stream."""
ROBUST_MEMORY_SALT = 4242
"""Salt of the robustness benchmark's per-scene draw of the "own + one" memory's other object."""
FAMILY_POSE_OFFSET = 500_000
"""Added to ``ROBUST_SET_SEEDS`` for the family benchmark's pose seeds (apart from the robustness scenes')."""
EVAL_SET_OBJECTS = 15
"""New instances per unseen split in a closed-loop seed set (30 episodes = 15 objects x 2 noise draws)."""

DEMO_SEED_STRIDE = 1_000_003
"""Prime stride between the noise-seed ranges of two collection seeds (attempt a of seed s: s * stride + a)."""

INITIAL_STATE_SALT = 7919
"""Salt of the initial-state stream of ``TaskEnv.reset`` (object pose, robot pose and joint noise)."""

OBSERVATION_SALT = 104729
"""Salt of the observation stream of ``TaskEnv.reset`` (point-cloud subsampling and FPS start)."""

INITIAL_OPENING_SALT = 1299709
"""Salt of the initial-opening stream of ``TaskEnv.reset``: tasks that start with their part open (a
``TaskSpec.initial_opening`` range) draw the opening here, so the object and robot noise stay those of the seed."""

# train_step_seed: its own affine map; the values are part of bit-identical resumption of training runs
_TRAIN_SEED_MUL, _TRAIN_STEP_MUL, _TRAIN_OFFSET = 1_000_003, 7_919, 12_345
EPOCH_SEED_OFFSET = 17
"""Added to the training seed for the batch-order stream, so it never equals a step's noise stream."""


def demo_noise_seed(collection_seed: int, attempt: int) -> int:
    """Noise seed of attempt ``attempt`` (0, 1, ...) of a demo collection with seed ``collection_seed``."""
    if attempt < 0 or collection_seed < 0:
        raise ValueError(f"need collection_seed >= 0 and attempt >= 0, got {collection_seed}, {attempt}")
    return int(collection_seed) * DEMO_SEED_STRIDE + int(attempt)


def eval_noise_seed(episode: int, base: int = EVAL_SEED) -> int:
    """Noise seed of evaluation episode ``episode`` (0, 1, ...)."""
    return int(base) + int(episode)


def families_disjoint(max_attempts: int, max_episodes: int, base: int = EVAL_SEED) -> bool:
    """Whether demo seeds of every collection seed >= 0 with at most ``max_attempts`` attempts and
    evaluation seeds ``base .. base + max_episodes - 1`` are disjoint (the interval argument above)."""
    if base < 0 or max_attempts < 0 or max_episodes < 0:
        return False
    s = base // DEMO_SEED_STRIDE  # the collection seed whose range the evaluation starts in, or after
    lo_ok = base >= s * DEMO_SEED_STRIDE + max_attempts  # evaluation starts after that range ends
    hi_ok = base + max_episodes <= (s + 1) * DEMO_SEED_STRIDE  # and ends before the next one begins
    return lo_ok and hi_ok


def train_step_seed(seed: int, step: int) -> int:
    """Seed of the torch generator of training step ``step`` (noise, timesteps) of a run with ``seed``."""
    return (seed * _TRAIN_SEED_MUL + step * _TRAIN_STEP_MUL + _TRAIN_OFFSET) % (2**63 - 1)
