"""The config of a DDPG-MP run (:class:`Config`): every field with its docstring, turned into the
command line of ``python -m training.ddpgmp`` by tyro; the variants and what they switch on; which
settings may change when a run is resumed."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from hybridmp.scenarios import SCENARIOS

from .paths import WEIGHTS_DIR
from .run_control import config_command

VARIANTS = ("ddpgmp", "ddpgmp-noexpert", "ddpgmp-her", "ddpg", "ddpg-her")
# what each variant uses: model-based actor, expert demonstrations, HER
_VARIANT = {"ddpgmp": (True, True, False), "ddpgmp-noexpert": (True, False, False), "ddpgmp-her": (True, False, True),
            "ddpg": (False, False, False), "ddpg-her": (False, False, True)}
# settings that may change when a run is resumed
_RESUMABLE = {"refill", "episodes", "max_wall_time", "resume", "threads", "device", "progress", "target_success", "test_queries",
              "validation_queries", "expert_workers", "expert_timeout", "run_dir", "reward_model", "policy_average", "slow_average", "max_steps",
              "actor_lr", "critic_lr", "hindsight", "risk_focus", "risk_scan", "risk_keep",
              "rescue", "rescue_back", "shield", "demo_bc", "demo_bc_batch", "demo_bc_filter", "checkpoint_every", "transition_model", "demo_cache", "planned_queries", "planned_timeout", "planned_max_draws"}


@dataclass(frozen=True)
class Config:
    """DDPG-MP settings (the paper's values by default)."""

    scenario: Literal["simple", "hard", "vision"] = "hard"
    """Workspace family to train on."""
    variant: Literal["ddpgmp", "ddpgmp-noexpert", "ddpgmp-her", "ddpg", "ddpg-her"] = "ddpgmp"
    """Algorithm: DDPG-MP, its ablations without experts / with HER, or plain DDPG (+HER)."""
    seed: int = 0
    """Seed of every generator (networks, queries, exploration, batches, OMPL)."""
    robot: str = "widowx"
    """Bundled robot name."""
    run_dir: Path | None = None
    """Run directory (default ``runs/<scenario>-<variant>[-gj][-withher|-noher]-s<seed>[-smoke]``: ``-gj`` with ``goal_joints``, ``-withher`` / ``-noher`` with ``hindsight`` set, ``-smoke`` for a smoke run); never the package's weights, and never shared by a smoke run and a real one."""
    episodes: int = 20_000
    """Stop after this many exploration episodes."""
    max_wall_time: float = 0.0
    """Stop after this many seconds of training (0: no limit); resumable."""
    episodes_per_cycle: int = 16
    """Exploration episodes per cycle."""
    updates_per_cycle: int = 40
    """Gradient updates per cycle."""
    batch_size: int = 512
    """Transitions per update."""
    replay_size: int = 1_000_000
    """Replay buffer capacity."""
    gamma: float = 0.99
    """Discount."""
    tau: float = 0.05
    """Soft target update rate (theta' <- tau theta + (1 - tau) theta')."""
    actor_lr: float = 1e-3
    """Actor Adam learning rate (may change on ``--resume``, e.g. to fine-tune)."""
    critic_lr: float = 1e-3
    """Critic Adam learning rate (may change on ``--resume``)."""
    grad_clip: float = 1.0
    """Gradient-norm clip of both networks."""
    actor_preact_l2: float = 1.0
    """L2 coefficient on the actor's tanh pre-activation."""
    critic_l2: float = 1e-7
    """L2 coefficient on the critic's weights."""
    random_action_prob: float = -1.0
    """Probability of a uniformly random direction (-1: the variant's, 0.02 DDPG-MP / 0.2 otherwise)."""
    noise_std: float = -1.0
    """Gaussian noise on the unit direction (-1: the variant's, 0.005 DDPG-MP / 0.05 otherwise)."""
    her_k: int = -1
    """HER 'future' relabels per step (-1: 4, vision 1)."""
    hindsight: bool | None = None
    """HER 'future' relabelling of every episode (None: the variant's choice). True with ``ddpgmp``: experts and HER together, as the authors' code's configuration had it (the paper's text treats HER as an alternative to the experts). May change on ``--resume``."""
    expert_limit: int = 8
    """At most this many expert demonstrations per cycle (for failed episodes)."""
    expert_timeout: float = 2.0
    """OMPL budget per demonstration (s). May change on ``--resume``."""
    expert_workers: int = 1
    """Processes planning the demonstrations while the updates run (0: plan in this process, between collection and updates). With workers, a cycle's demonstrations join the replay buffer after the next cycle's updates (one cycle later); the results do not depend on it."""
    refill: int = 100_000
    """After resuming from a checkpoint without its replay buffer (``compact.pt``), collect this many transitions before updating again (updates on a near-empty buffer undo training)."""
    max_steps: int = 200
    """Step cap of a training episode (fresh queries have no expert path to scale from); may change on ``--resume`` (a longer cap only lengthens later episodes; stored transitions stay valid)."""
    reward_model: Path | None = None
    """Reward/transition model file (default ``training/weights/reward_<scenario>.pt``)."""
    transition_model: Literal["learned", "exact"] | None = None
    """The model-based actor's p~ and r~: the pretrained network (``learned``: ``reward_model``) or the exact box geometry (``exact``: signed distances of the arm's rectangles to the boxes and to itself at the mid-step and next joints, training.box_model; used only in the actor update). None: ``exact`` on vision (the representation study's choice), ``learned`` on simple and hard. May change on ``--resume``."""
    test_every: int = 25
    """Test (and checkpoint) every this many cycles."""
    goal_joints: bool = False
    """Also feed the goal's joints (the query's goal configuration; an expert's demonstration plans to it) to actor and critic, as the authors' code did (the paper's text: the goal point only). The reward model still reads the point."""
    risk_focus: float = 0.0
    """Share of the model-based actor's batch drawn from *risky* states (0: the paper's uniform batch): before each cycle's updates ``risk_scan`` replay states are ranked by the collision probability ``p~`` gives the actor's own step, and the ``risk_keep`` highest are the pool. May change on ``--resume``."""
    risk_scan: int = 50_000
    """Replay states scanned per cycle for ``risk_focus``."""
    risk_keep: int = 512
    """Riskiest scanned states kept as the cycle's pool for ``risk_focus``."""
    planned_queries: bool | None = None
    """(``--planned-queries`` / ``--no-planned-queries``; None: on for vision, where most uniform draws have no path, off for simple and hard.) Train only on queries the expert planned: a background job draws fresh training queries and keeps those OMPL solves within ``planned_timeout`` (most uniform vision draws have no path at all), one cycle ahead; a failed episode's demonstration is the path already planned (variants without experts, ``ddpg`` and ``ddpg-her``, train on the same feasible queries and never see the paths: the baselines of the vision table). May change on ``--resume``."""
    planned_timeout: float = 0.5
    """OMPL budget (s) per drawn query for ``planned_queries`` (on vision, 0.5 s finds ~96 % of the paths 2 s finds)."""
    planned_max_draws: int = 96
    """At most this many draws per cycle for ``planned_queries`` (a short cycle is topped up with unplanned draws)."""
    rescue: bool = False
    """Also plan a *rescue* demonstration for each failed episode, from where it went wrong to its goal: its last state when it ran out of steps, ``rescue_back`` steps before the step that collided otherwise (the states the policy itself reaches, with the expert's way on from there; the paper plans from the start only). Within ``expert_limit``, after the demonstrations from the start. May change on ``--resume``."""
    rescue_back: int = 5
    """Steps before a collision that a rescue demonstration starts from."""
    shield: float = 0.0
    """Metres: explore through the planner's clearance shield with this margin (hybridmp.shield, on by default in the planner: where a step would bring the arm within the margin of a box, its direction turns along the clearance gradient); the replay stores the shielded steps, and tests and validation roll out through the shield too, as the planner does (0: off, the paper's: the policy's own directions). May change on ``--resume``."""
    demo_bc: float = 0.0
    """Weight of a behavioural-cloning term on expert demonstrations added to the actor loss, with the Q-filter of Nair et al. (2018): each update also draws ``demo_bc_batch`` rows of the demonstrations in the replay buffer and pulls the actor's direction towards the demonstrated one where the critic rates the expert's above the actor's (training.agent.demo_bc_loss; 0: off, the paper's). May change on ``--resume``."""
    demo_bc_batch: int = 128
    """Demonstration rows per update for ``demo_bc``."""
    demo_bc_filter: bool = True
    """``demo_bc`` with the Q-filter (``--no-demo-bc-filter``: clone every demonstrated direction)."""
    policy_average: float = 0.005
    """Rate per update of an exponential moving average of the actor's weights, tested beside the actor (the better of the two can become the best policy; 0: the actor only)."""
    slow_average: float = 0.0
    """Rate per update of a second, slower moving average, tested beside actor and average (and a candidate for the best policy; 0: none). May change on ``--resume``; started then from the average's weights."""
    test_queries: int = 200
    """Test queries (the first ones of the test split)."""
    validation_queries: int = 1000
    """Validation queries for the best test policy at the end."""
    target_success: float = 1.0
    """Stop early once the test success reaches this."""
    view: Literal["encoder", "sdf-grid", "sdf-local", "box-local", "frozen-encoder"] | None = None
    """Vision (None: ``sdf-local``, the representation study's choice; simple and hard read no image): what actor and critic read of the workspace's occupancy image: the paper's conv encoder trained end to end (``encoder``), or a fixed vector computed once per workspace, the signed distance field min-pooled over an 11 x 22 grid (``sdf-grid``: no learned encoder, about 5x cheaper updates; the planner computes the same vector from a user's boxes), or that grid plus the field's minimum over each moving link at the current joints (``sdf-local``, differentiable in the joints), or that grid plus each moving link's exact signed distance to the nearest box (``box-local``: boxes only, at most 8; hybridmp.arm_boxes), or the 512 features of an encoder pretrained once on other workspaces and frozen (``frozen-encoder``, see ``view_encoder``)."""
    view_encoder: Path | None = None
    """``--view frozen-encoder``: the pretrained encoder file (default ``training/weights/view_encoder.pt``, made by ``python -m training.view_pretrain``)."""
    warm_start: Path | None = None
    """Start the actor (and its targets and averages) from this policy file, e.g. an imitation run's ``best_policy.pt`` (``python -m training.imitation``; the same network); see ``warm_start_demos``."""
    warm_start_demos: int = 0
    """With ``warm_start``: put the first this many expert demonstrations of the scenario's corpus (``training.demo_corpus``, cached in ``demo_cache``) in the replay buffer and run ``warm_start_critic`` critic-only updates on them before the first actor update."""
    warm_start_critic: int = 2000
    """Critic-only updates on the warm-start demonstrations (the critic learns the warm actor's values first)."""
    warm_start_actor_delay: int = 0
    """With ``warm_start``: the first this many updates of the run are critic-only (the actor stays the imitation policy while the critic learns its values on its own episodes, failures included)."""
    warm_start_anchor: float = 0.0
    """With ``warm_start``: weight of the cosine distance between the actor's directions and the (frozen) imitation policy's at the batch states, added to the actor loss and decaying linearly to 0 over ``warm_start_anchor_updates`` actor updates (training.agent.anchor_loss)."""
    warm_start_anchor_updates: int = 20000
    """Actor updates over which ``warm_start_anchor`` decays to 0."""
    warm_start_timeout: float | None = None
    """The warm-start corpus's OMPL budget per demonstration (s; part of its cache key, as ``training.imitation --expert-timeout``); None: ``expert_timeout``."""
    demo_cache: Path = Path("runs/demos")
    """Where demonstration corpora are cached (shared with ``training.imitation``)."""
    resume: bool = False
    """Continue the run in ``run_dir`` from its checkpoint."""
    checkpoint_every: float = 300.0
    """Also write a checkpoint whenever this many seconds of wall time have passed since the last one (a killed run loses at most that; 0: only at tests). May change on ``--resume``."""
    device: str = "cpu"
    """Torch device of the networks (``cpu`` or ``cuda``)."""
    threads: int = 1
    """Torch CPU threads."""
    progress: bool = True
    """Show a progress bar."""
    smoke: bool = False
    """Tiny budget for CI: a few cycles, small batches, 8 test queries (vision: the first 20 workspaces of the family)."""

    def __post_init__(self) -> None:
        if self.scenario not in SCENARIOS:
            raise ValueError(f"unknown scenario {self.scenario!r}; choose one of {', '.join(SCENARIOS)}")
        if self.variant not in VARIANTS:
            raise ValueError(f"unknown variant {self.variant!r}; choose one of {', '.join(VARIANTS)}")
        for name in ("episodes", "episodes_per_cycle", "updates_per_cycle", "batch_size", "replay_size",
                     "test_every", "test_queries", "max_steps", "threads"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if not 0 < self.tau <= 1 or not 0 <= self.gamma < 1:
            raise ValueError("tau must be in (0, 1] and gamma in [0, 1)")
        if not 0 <= self.risk_focus < 1 or self.risk_scan < 1 or self.risk_keep < 1:
            raise ValueError(f"risk_focus must be in [0, 1), risk_scan and risk_keep >= 1, got {self.risk_focus}, "
                             f"{self.risk_scan} and {self.risk_keep}")
        if not self.checkpoint_every >= 0 or not self.max_wall_time >= 0:
            raise ValueError(f"checkpoint_every and max_wall_time must be >= 0 seconds, got {self.checkpoint_every} "
                             f"and {self.max_wall_time}")
        if self.rescue_back < 0:
            raise ValueError(f"rescue_back must be >= 0, got {self.rescue_back}")
        if not 0 <= self.shield <= 0.01:
            raise ValueError(f"shield must be 0 (off) or a margin in (0, 0.01] m, got {self.shield}")
        if not self.planned_timeout > 0 or self.planned_max_draws < 1:
            raise ValueError(f"planned_timeout must be > 0 and planned_max_draws >= 1, got {self.planned_timeout} "
                             f"and {self.planned_max_draws}")
        if self.warm_start_demos < 0 or self.warm_start_critic < 0:
            raise ValueError("warm_start_demos and warm_start_critic must be >= 0")
        if self.warm_start_actor_delay < 0 or self.warm_start_anchor < 0 or self.warm_start_anchor_updates < 1:
            raise ValueError("warm_start_actor_delay and warm_start_anchor must be >= 0, warm_start_anchor_updates >= 1")
        if (self.warm_start_actor_delay or self.warm_start_anchor) and self.warm_start is None:
            raise ValueError("warm_start_actor_delay and warm_start_anchor need --warm-start (the imitation policy)")
        if self.warm_start_timeout is not None and not self.warm_start_timeout > 0:
            raise ValueError(f"warm_start_timeout must be positive (s), got {self.warm_start_timeout!r}")
        if self.warm_start_demos and self.warm_start is None:
            raise ValueError("warm_start_demos needs --warm-start (the policy whose values the critic learns)")
        if self.rescue and not self.experts:
            raise ValueError(f"rescue needs expert demonstrations; {self.variant!r} has none")
        if not 0 <= self.policy_average <= 1 or not 0 <= self.slow_average <= 1:
            raise ValueError(f"policy_average and slow_average must be in [0, 1], got {self.policy_average} and "
                             f"{self.slow_average}")
        if not self.demo_bc >= 0 or self.demo_bc_batch < 1:
            raise ValueError(f"demo_bc must be >= 0 and demo_bc_batch >= 1, got {self.demo_bc} and {self.demo_bc_batch}")
        if self.demo_bc > 0 and not self.experts:
            raise ValueError(f"demo_bc needs expert demonstrations; {self.variant!r} has none")
        if self.risk_focus > 0 and not self.model_based:
            raise ValueError(f"risk_focus needs the reward model of a model-based variant; {self.variant!r} "
                             "has none")

    # the variant's choices
    @property
    def model_based(self) -> bool:
        return _VARIANT[self.variant][0]

    @property
    def experts(self) -> bool:
        return _VARIANT[self.variant][1]

    @property
    def her(self) -> bool:
        return _VARIANT[self.variant][2] if self.hindsight is None else self.hindsight

    @property
    def label(self) -> str:
        """The variant with what was added to it (goal joints, HER)."""
        extra = [" + HER"] if self.hindsight and not _VARIANT[self.variant][2] else []
        extra += [" without HER"] if self.hindsight is False and _VARIANT[self.variant][2] else []
        return self.variant + "".join(extra) + (" + goal joints" if self.goal_joints else "")

    def resolved(self) -> Config:
        """The config with every 'variant default' filled in (and the smoke budget applied)."""
        mp_noise = self.variant == "ddpgmp"
        vision = self.scenario == "vision"
        c = dataclasses.replace(
            self,
            random_action_prob=self.random_action_prob if self.random_action_prob >= 0 else (0.02 if mp_noise else 0.2),
            noise_std=self.noise_std if self.noise_std >= 0 else (0.005 if mp_noise else 0.05),
            her_k=self.her_k if self.her_k >= 0 else (1 if vision else 4),
            view=self.view or ("sdf-local" if vision else "encoder"),
            transition_model=self.transition_model or ("exact" if vision else "learned"),
            planned_queries=vision if self.planned_queries is None else self.planned_queries,
            run_dir=self.run_dir or Path("runs") / f"{self.scenario}-{self.variant}{'-gj' if self.goal_joints else ''}"
                                                   f"{'' if self.hindsight is None else '-withher' if self.hindsight else '-noher'}"
                                                   f"-s{self.seed}{'-smoke' if self.smoke else ''}",
            reward_model=self.reward_model or WEIGHTS_DIR / f"reward_{self.scenario}.pt")
        if self.smoke:
            c = dataclasses.replace(c, episodes=min(c.episodes, 48), warm_start_demos=min(c.warm_start_demos, 40),
                                    warm_start_critic=min(c.warm_start_critic, 5), updates_per_cycle=4, batch_size=64,
                                    warm_start_timeout=None if c.warm_start_timeout is None else min(c.warm_start_timeout, 1.0),
                                    replay_size=20_000, test_every=1, test_queries=8, validation_queries=8,
                                    expert_limit=2, expert_timeout=1.0, max_steps=min(c.max_steps, 40),
                                    planned_max_draws=min(c.planned_max_draws, 32))
        return c

    def to_json(self) -> dict:
        return {k: str(v) if isinstance(v, Path) else v for k, v in dataclasses.asdict(self).items()}

    @staticmethod
    def command_of(record: dict) -> str:
        """The ``python -m training.ddpgmp`` command that makes a run's config from its JSON
        record (:meth:`to_json`; :func:`training.run_control.config_command`)."""
        base = Config(scenario=record["scenario"], variant=record.get("variant", "ddpgmp"),
                      smoke=bool(record.get("smoke"))).resolved()
        return config_command("training.ddpgmp", record, base, first=("scenario", "variant", "seed"))
