"""The screening runs of issue 35 ("learn inverted flight from scratch"): one arm, one seed,
from scratch, at a fixed budget, scored during training by the protocol's validation tracks
(``TrainConfig.validation``) and afterwards by ``aster-jax eval RUN --track random --seed 2``.

    .venv/bin/python experiments/inverted/screen.py ARM --seed S --out runs/screen/ARM-sS

Runs again with the same arguments resume the run. Arms: ``ARMS`` below; each is overrides of
the screening baseline (the issue's first screens: the default preset, the heading-frame
observation, a 2 s stall limit, 4e7 env-steps) and, where the task changes, a plug-in env from
``plugins.py`` (the package is not changed by a screen).
"""

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import plugins  # noqa: E402
import reveal  # noqa: E402
import rslhead  # noqa: E402

from aster_jax import config as C  # noqa: E402
from aster_jax import train  # noqa: E402
from aster_jax.env import AsterEnv  # noqa: E402

BASELINE = ["env.obs.frame=heading", "env.episode.waypoint_timeout_s=2.0", "ppo.total_env_steps=40000000",
            "validation.every=100", "validation.tracks=100", "validation.seed=2"]

# the package's options of --preset aster as of 2026-12-24 (config.PRESETS["aster"] since 2026-12-25
# is arm aster-height-rslbatch: these, the height input and RSLBATCH) over the screening baseline
ASTER = ["env.obs.reveal_distance=1.5", "env.roll_seed.share=0.6", "env.reward.r_stall=27.251088"]

# rsl_rl's batch geometry as the Genesis drone examples run it (H4's rslbatch)
RSLBATCH = ["ppo.num_envs=4096", "ppo.num_minibatches=4", "ppo.num_epochs=5", "ppo.desired_kl=0.01",
            "ppo.network.init_std=1.0", "validation.every=25"]

ARMS = {
    "baseline": ([], AsterEnv),
    # the budget: the baseline's waypoints were still rising at 4e7 (screening_curves.png); the same
    # run (no schedule depends on the budget, so its first 4e7 env-steps are the baseline's) for 2e8
    "long2e8": (["ppo.total_env_steps=200000000"], AsterEnv),
    "looptop50": ([], lambda cfg: plugins.LoopTopEnv(cfg, share=0.5)),
    "looptop100": ([], lambda cfg: plugins.LoopTopEnv(cfg, share=1.0)),
    # hypothesis 5: a flip from upright puts the payload on the rotor side for most of the turn,
    # at -r_exceed = -3 per step (some -90 over 0.3 s) against at most ~25 for the pass
    "rexceed03": (["env.reward.r_exceed=0.3"], AsterEnv),
    # hypothesis 1 in full: loop-top frames for half the inverted gates and the thrust-axis test
    "axislooptop50": ([], lambda cfg: plugins.ThrustAxisLoopTopEnv(cfg, share=0.5)),
    # hypotheses 3 and 6: failed upright-to-inverted transitions restart from their start,
    # the policy's own state after the upright gate (plugins.RetryEnv)
    "retry50": ([], lambda cfg: plugins.RetryEnv(cfg, p_retry=0.5)),
    "retry90": ([], lambda cfg: plugins.RetryEnv(cfg, p_retry=0.9, max_uses=8)),
    # hypothesis 5, the sampler: inverted training gates >= 1.5 m high, <= 0.5 m below the previous
    "highinv": ([], lambda cfg: plugins.HighInvertedEnv(cfg, lo=1.5, max_drop=0.5)),
    # hypothesis 4, the batch: the rsl_rl / Genesis-example geometry (8x the envs: 8x the attempts
    # per update; 4 minibatches x 5 epochs; adaptive learning rate at KL 0.01; initial std 1.0)
    "rslbatch": (RSLBATCH, AsterEnv),
    # rslbatch + a stall costing what an immediate crash costs (present value; plugins.StallCostEnv):
    # rslbatch, like retry90, learned to wait in front of the inverted gates
    "rslbatch-stallcost": (RSLBATCH,
                           lambda cfg: plugins.StallCostEnv(cfg, gamma=0.995)),
    # hypothesis 4, the policy head: rsl_rl's Gaussian (state-independent std from 1.0, actions
    # clipped in the env, deployed as clip(mean)) instead of the tanh-squashed one (rslhead.py);
    # alone, and with rslbatch's geometry (rsl_rl's PPO as a whole). Score with rslhead.py eval.
    "rslhead": (["ppo.network.init_std=1.0"], lambda cfg: (rslhead.install(), rslhead.ClipEnv(cfg))[1]),
    "rsl": (["ppo.num_envs=4096", "ppo.num_minibatches=4", "ppo.num_epochs=5", "ppo.desired_kl=0.01",
             "ppo.network.init_std=1.0", "validation.every=25"],
            lambda cfg: (rslhead.install(), rslhead.ClipEnv(cfg))[1]),
    # hypothesis 2 by a directed generator: 30 % of the resets on a forward-flown half-roll into an
    # inverted gate placed where it ends (plugins.RollSeedEnv; roll_stats.py)
    "rollseed30": ([], lambda cfg: plugins.RollSeedEnv(cfg, share=0.3)),
    # the dose (rollseed30-s0 passed 23 % of upright roll seeds at 4e7, s1 none) and rslbatch's
    # batch (upright flight three times faster) with the roll seeds
    "rollseed60": ([], lambda cfg: plugins.RollSeedEnv(cfg, share=0.6)),
    # roll seeds whose flight before the roll is as flight has it (tilted up to 30 deg, the cable
    # swinging, random rates and thrust; roll_stats.py --wide: 49 % feasible, so share 0.6 gives
    # ~29 % of the resets, rollseed30's dose)
    "rollwide60": ([], lambda cfg: plugins.RollSeedEnv(cfg, share=0.6, tilt0_deg=30.0, cable0_deg=30.0, swing0=2.0,
                                                       pre_rate=0.3, pre_thrust=0.3)),
    # the timing (attempt_tilt.py: from-scratch policies turn over 1.6-1.8 m before the gate, the
    # shipped policy 0.58 m): roll seeds whose roll ends AT the gate (0-2 steps of coasting), the
    # roll begun with more thrust, at rollseed60's dose
    "rolllate60": ([], lambda cfg: plugins.RollSeedEnv(cfg, share=0.6, n_post=(0, 2), thrust=(0.3, 0.9))),
    # the transition's geometry (attempt_tilt.py: from-scratch policies roll 0.26-0.5 s after the
    # upright gate with the inverted gate 72-115 deg off their velocity; the shipped policy turns
    # first, to 18 deg, and rolls at 0.75 s): roll seeds after a banked turn (plugins.TurnRollSeedEnv;
    # roll_stats.py --turn: 53 % feasible, so share 0.8 gives ~42 % of the resets)
    "turnroll80": ([], lambda cfg: plugins.TurnRollSeedEnv(cfg, share=0.8)),
    # the same finding read as an observation problem: the policies follow the current waypoint's
    # attitude as soon as they see it. An inverted waypoint shown as the upright one of the same
    # heading while farther than 1.5 m and the body upright (reveal.py; the test and the reward
    # unchanged). Score with reveal.py eval.
    "reveal15": ([], lambda cfg: (reveal.install(cfg.obs, 1.5), AsterEnv(cfg))[1]),
    # the two halves together: rollseed60 learned the roll on its seeds but began it at once after
    # every upright gate; with the gate revealed at 1.5 m the flight meets the roll seeds' situation
    # (the gate ahead, about a roll's length away) only when it is there
    "reveal15-rollseed60": ([], lambda cfg: (reveal.install(cfg.obs, 1.5), plugins.RollSeedEnv(cfg, share=0.6))[1]),
    # reveal15-rollseed60-s1 waited in front of the inverted gates (65 % of its attempts stalled):
    # the same with a stall priced as an immediate crash (plugins.StallCostEnv's price)
    "reveal15-rollseed60-stallcost": ([], lambda cfg: (reveal.install(cfg.obs, 1.5),
                                                       plugins.RollSeedStallCostEnv(cfg, share=0.6))[1]),
    # the combination rolled at the reveal with the gate still 53-151 deg off its velocity: the
    # gate revealed only within 1.5 m AND within 45 deg of the horizontal velocity
    "reveal15c45-rollseed60-stallcost": ([], lambda cfg: (reveal.install(cfg.obs, 1.5, 45.0),
                                                          plugins.RollSeedStallCostEnv(cfg, share=0.6))[1]),
    # the dose: reveal15-rollseed60-stallcost learned the roll on both seeds but flew upright worse
    # than the baseline (0.72-0.93 waypoints against 1.38-1.65): half its roll seeds
    "reveal15-rollseed30-stallcost": ([], lambda cfg: (reveal.install(cfg.obs, 1.5),
                                                       plugins.RollSeedStallCostEnv(cfg, share=0.3))[1]),
    # the turn before the roll: turnroll80 alone learned no roll (plugins.TurnRollSeedEnv), but the
    # reveal now keeps the gate hidden during the seeds' banked turn, so the turn-roll seeds meet
    # the combination's flight where it rolls too early (the gate 53-151 deg off the velocity)
    "reveal15-turnroll80-stallcost": ([], lambda cfg: (reveal.install(cfg.obs, 1.5),
                                                       plugins.TurnRollSeedStallCostEnv(cfg, share=0.8))[1]),
    # the recipe as the package now has it (--preset aster at the screening budget; the same env
    # as reveal15-rollseed60-stallcost, preset_check.py): the base of the arms below
    "aster": (ASTER, AsterEnv),
    # the protocol's start: 31 % of its tracks open with an inverted gate 1 m ahead of a hover,
    # and no from-scratch policy passes one (aster at 2e8 ends 288 and 311 of 1000 tracks
    # there); 20 % of the composite resets start as the protocol does, before an inverted gate
    "aster-hoverinv20": (ASTER, lambda cfg: plugins.HoverStartEnv(cfg, share=0.2, p_inverted=1.0)),
    # the pass itself: from scratch the policy dives through its inverted gates and then hits the
    # floor after the low ones (results/screening.md, "What follows an inverted gate"); the roll
    # seeds dive too. Here the roll seeds' thrust is cut where the body passes 90 deg, so that
    # they pass their gate level (plugins.LevelRollEnv; roll_stats.py --level)
    "aster-levelroll": (ASTER, lambda cfg: plugins.LevelRollEnv(cfg, share=0.6)),
    # the floor: the paper's observation has no absolute position, so a policy cannot tell an
    # inverted gate 0.6 m above the floor (where a dive ends on it) from one at 2.8 m; the shipped
    # policy observes its height (lineage stage Q2h: 773 -> 844 of 1000), the preset does not.
    # The package's option, no plug-in
    "aster-height": (ASTER + ["env.obs.height=true"], AsterEnv),
    # the two together: at 2e8 the height input passes more inverted gates but its passes at the
    # low gates are as unrecoverable as the preset's (recoverable.py: 30-33 % at 0.5-1 m, the
    # shipped policy's 97 %), and the preset's roll seeds, 60 % of its resets, pass their gates
    # in states no simple controller recovers from (0-1 % below 1.5 m, 45 % in all; the level roll
    # seeds 97 %). So: seeds whose passes can be survived, and the height to know where it matters
    "aster-height-levelroll": (ASTER + ["env.obs.height=true"], lambda cfg: plugins.LevelRollEnv(cfg, share=0.6)),
    # H10, practice after the pass: H9's passes at 0.5-1 m are survivable by a simple controller
    # in 58-61 % (recoverable.py, 2e8) but the protocol's upright gate after them is reached on
    # 0 of 72; training meets a post-pass state only after the policy's own passes. Here a third
    # of H9's roll seeds start AT their (survivable) gate, just passed (plugins.PassSeedEnv)
    "aster-height-passseed": (ASTER + ["env.obs.height=true"], lambda cfg: plugins.PassSeedEnv(cfg, share=0.6)),
    # H11, the price of a crash after a pass: H10's policies recover from their own pass seeds as
    # often as the shipped policy (pass_eval.py) but not after their own passes, which are dives
    # (v_z p10 -4 m/s at the low gates, thrust 0.1-0.4 weights; the shipped policy's 0.03). A
    # traversal earns C = 5 to C + lambda_1 + lambda_2 = 25, a crash costs r_bound = 10 (Table I):
    # a pass followed by a crash within 0.5 s still nets a positive return, a local optimum. Here
    # a crash costs 25 (and the stall, as in the preset, what an immediate crash is worth 2 s
    # later: 25 / 0.995^200)
    # H12, the pull-up: H9's level roll seeds entered from above, descending, as the protocol's low
    # inverted gates are (protocol_passes.py --approach, roll_profile.py); closed at 2e8
    "aster-height-pullup": (ASTER + ["env.obs.height=true"], lambda cfg: plugins.PullUpRollEnv(cfg, share=0.6)),
    "aster-height-crash25": (ASTER + ["env.obs.height=true", "env.reward.r_bound=25.0", "env.reward.r_stall=68.127721"],
                             AsterEnv),
    # H13, the batch again, now that the seeds and the reveal cross the barrier: rslbatch's geometry
    # (4096 envs x 32 steps, 4 minibatches x 5 epochs, adaptive learning rate at KL 0.01, initial
    # std 1.0; H4 at 4e7 learned upright flight 3x faster per env-step but stalled at the inverted
    # gates, before the stall was priced) on H8's env (aster-height); --preset aster since 2026-12-25
    "aster-height-rslbatch": (ASTER + ["env.obs.height=true"] + RSLBATCH, AsterEnv),
    # H14, practice from the policy's own approach: on the protocol the from-scratch policies roll
    # from level flight 0.4-0.85 m above the low inverted gates and dive through them
    # (protocol_passes.py --approach), states that no seed starts from. Here (RetryEnv, H3 + H6 of
    # the issue, now on H8's env with the stall priced) an upright-to-inverted transition that ends
    # before the gate AFTER the inverted one restarts from its start, the policy's own state just
    # after the upright gate (p 0.5, each start at most 4 times): the crash after the pass is retried too
    "aster-height-retry2": (ASTER + ["env.obs.height=true"],
                            lambda cfg: plugins.RetryEnv(cfg, p_retry=0.5, max_uses=4, through=2)),
    # H16, the discount: H13's successful tracks end at 8.9 s median, p90 9.8 s, against the 10 s
    # limit (11-15 % of its tracks time out at 2.79e8), and no reward term but the discount asks for
    # speed (progress 0, as in the paper). rsl_rl's gamma 0.99 (the shipped lineage's) instead of
    # 0.995; the stall priced by the same rule, r_bound / gamma^200 = 74.6. Closed at 1.245e8:
    # worse than H13 on every count, its upright legs no faster
    "aster-height-rslbatch-g99": (ASTER + ["env.obs.height=true"] + RSLBATCH
                                  + ["ppo.gamma=0.99", "env.reward.r_stall=74.638187"], AsterEnv),
    # H15, which part of H13's geometry carries its gain: H13's learning rate, adapted at KL 0.01
    # (1e-3 to 2.5e-3 there, against the fixed 3e-4 of the 512-env arms), and its initial std 1.0,
    # on H8's 512 envs x 32 steps, 8 minibatches x 2 epochs (88-99k env-steps/s here, H13's 48-50k).
    # Ahead of H13 to ~1.2e8 per env-step, behind at 2e8 (46-50 tracks against 64-106). Closed at
    # 4.1e8: 137 / 214 tracks against H13's 405 / 379
    "aster-height-kl": (ASTER + ["env.obs.height=true", "ppo.desired_kl=0.01", "ppo.network.init_std=1.0"],
                        AsterEnv),
    # H17, the envs within the batch: H13 with the paper's 8,192 environments instead of 4,096 (x 32
    # steps, 4 minibatches x 5 epochs: twice the samples per update, half the updates per env-step).
    # H15 showed the larger batch carries H13's gain after 1.2e8; this asks whether more of it does.
    # Closed at 2e8: 53 / 7 tracks against H13's 106 / 64, behind from 1.2e8 on
    "aster-height-rsl8192": (ASTER + ["env.obs.height=true"] + RSLBATCH + ["ppo.num_envs=8192"], AsterEnv),
    # H18, the other way along H17's axis: H13 with 8 minibatches instead of 4 (x 5 epochs, 4096 envs:
    # the same samples and epochs, twice the updates per env-step, minibatches of 16,384). H17 (half
    # H13's updates per env-step) fell behind H13 from 1.2e8 on. Closed at 2e8: 16 / 77 tracks
    "aster-height-rslmb8": (ASTER + ["env.obs.height=true"] + RSLBATCH + ["ppo.num_minibatches=8"], AsterEnv),
    # H19, the noise the policy trains under: H13 without the entropy bonus (ppo.entropy_coef 0 instead
    # of 1e-3). H13's pre-tanh std stays ~0.34 per action at 4.1e8 (entropy 1.3-1.4 over four actions,
    # rising again late in seed 1) while its validation plateaus from 3.5e8; the shipped policy ended
    # its lineage at entropy_coef 0 (its std 0.09 on average over the states it visits, entropy -7.0);
    # at a std of 0.3 its mean passes 78 % of its inverted attempts, at 0.05 83 % (the noise table).
    # Closed at 2e8: 35 / 6 tracks against H13's 106 / 64, behind from ~1.4e8
    "aster-height-ent0": (ASTER + ["env.obs.height=true"] + RSLBATCH + ["ppo.entropy_coef=0.0"], AsterEnv),
    # H20, the other way along H19's axis: H13 with four times the entropy bonus (ppo.entropy_coef
    # 4e-3, the issue's ~0.004 of the rsl_rl settings of the paper's group). Without the bonus (H19)
    # the std fell below H13's from 5e7 on and the validation fell behind from ~1.4e8. At 1.245e8:
    # 304 / 112 tracks against H13's 13 / 5 (H13 at 4.1e8: 405 / 379); at 2e8 613 / 175 (H13 106 / 64);
    # at 4.1e8 734 / 323: the seeds overlap H13's, and its deployed commands chatter (H21)
    "aster-height-ent4": (ASTER + ["env.obs.height=true"] + RSLBATCH + ["ppo.entropy_coef=0.004"], AsterEnv),
    # H21, H20's chatter priced: H20's deterministic policy jumps its pitch-rate command by more than
    # half the range on 55 % of the protocol's steps (command_rate.py; the shipped policy 0 %), which
    # the paper's smoothness weight (lambda_3 1e-4: 2e-4 for a jump of 2) hardly prices. Here 30x
    # the weight: H20's chatter (|a_t - a_t-1| ~1.6 a step) then costs ~3 of its return of ~117 a
    # training episode, the smooth shipped policy's ~0.2. At 1.245e8: 76 / 251 tracks (H20 304 / 112),
    # pitch-rate jumps on 22-28 % of the steps (H20 50 %): half the chatter, learning within H20's spread
    "aster-height-ent4-smooth": (ASTER + ["env.obs.height=true"] + RSLBATCH
                                 + ["ppo.entropy_coef=0.004", "env.reward.lambda_3=0.003"], AsterEnv),
    "rslbatch-rollseed30": (RSLBATCH,
                            lambda cfg: plugins.RollSeedEnv(cfg, share=0.3)),
}


def arm_config(arm: str, seed: int = 0, extra=()) -> C.TrainConfig:
    """The config a new run of ``arm`` starts from (the screening baseline, the arm's overrides)."""
    return C.apply_overrides(C.preset("default"), BASELINE + ARMS[arm][0] + [f"seed={seed}"] + list(extra))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("arm", choices=sorted(ARMS))
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", required=True)
    ap.add_argument("--set", dest="extra", action="append", default=[],
                    help="more overrides (a smaller test; on resume, a longer budget)")
    args = ap.parse_args(argv)
    overrides, make_env = ARMS[args.arm]
    out = Path(args.out)
    if (out / "config.json").exists():
        cfg = train.rundir.read_config(out)
        # on resume, --set may change only train.RESUMABLE (e.g. a longer ppo.total_env_steps: no
        # schedule depends on the budget, so a longer run's first steps are the shorter one's)
        result = train.train(None, resume=out, overrides=args.extra, env=make_env(cfg.env))
    else:
        cfg = arm_config(args.arm, args.seed, args.extra)
        result = train.train(cfg, out, env=make_env(cfg.env))
    print(f"{args.arm} seed {args.seed}: {result.env_steps} env-steps, compile {result.compile_s:.0f} s, "
          f"train {result.train_s:.0f} s, eval {result.eval_s:.0f} s; last: "
          + ", ".join(f"{k} {v:.3g}" for k, v in result.last_metrics.items() if k.startswith("eval/")))
    return 130 if result.interrupted else 0


if __name__ == "__main__":
    sys.exit(main())
