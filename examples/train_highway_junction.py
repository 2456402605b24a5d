"""Train MAGIC with MAPPO on the highway-env junction (the ``highway_junction`` preset: light
traffic, p_arrive 0.03), warm-started from the scripted yield rule, and compare the success rate
(no crash and no car timed out in the episode, 64 evaluation episodes, sampled actions) with the
untrained policy. Needs highway-env (``pip install magicgnn[highway]``).

    python examples/train_highway_junction.py [--total-steps 200000] [--seed 0] [--run-dir runs/example_hj]
        [--p-arrive 0.03] [--teacher highway_yield | none] [--head-hidden 0]

The recipe is the preset's (MAGIC as for PP-5, but 2 heads in the scheduler's encoder): MAPPO
(Adam, GAE 0.95, value normalisation, ratio and value clipping 0.2) with 5 epochs of 2
minibatches, 64 envs x 20 steps per update, lr 7e-4 and the entropy bonus 0.01 both decayed
linearly to 0 over the run, so the policy settles at the end of the budget.

The teacher (``magicgnn.rl.teachers``, docs/training.md "Learning from a teacher") is the yield
rule, which reads every car's position; the student sees only its own car and its messages.
For the first 60k env steps the rule drives every car and the student learns by behaviour
cloning alone (``teacher_pretrain_steps``); then the rule's action is executed with probability
0.5 decayed to 0 over 60k steps (DAgger) and the cloning weight 1.0 decays to 0 over 100k, while
MAPPO trains on the student's own choices. ``--teacher none`` is reinforcement learning alone.
Its figures (3 seeds each way) are in docs/results.md, "Highway junction".

It prints the before/after line, the cars that crashed, timed out and went through per episode,
the greedy success, the training success over the last 20% of the updates, and this process's
CPU time. For scale (``experiments/highway_baselines.py``): always-gas succeeds 0.81 here
(crashes), always-brake 0.27 (timeouts), the yield rule 0.98 on these 64 episodes.

``--gif PATH`` then writes one episode of the trained policy (greedy actions) as a GIF with the
learned communication graph drawn over the junction: a line from each sending car to each car
that receives its message (round ``--gif-round``), thicker at the receiver's end.
``--gif-from RUN_DIR`` only draws that GIF from a trained run or model folder (no training).

The same run from the command line::

    magicgnn train --preset highway_junction --set teacher=highway_yield \\
        teacher_pretrain_steps=60000 bc_coef=1.0 bc_decay_steps=100000 dagger_beta=0.5 \\
        dagger_beta_decay_steps=60000
"""
import math
import time

import numpy as np
import torch

from magicgnn.runs import comparison_line, from_preset, train_and_compare
from magicgnn.runs._examples import example_parser  # the examples' shared options
from magicgnn.rl.evaluate import evaluate
from magicgnn.rl.logger import read_metrics

# the warm start from the yield rule (magicgnn.envs.highway_scripted; TrainConfig's teacher fields)
TEACHER = dict(teacher_pretrain_steps=60_000, bc_coef=1.0, bc_decay_steps=100_000, dagger_beta=0.5,
               dagger_beta_decay_steps=60_000)
ap = example_parser(__doc__.split("\n")[0], total_steps=2e5, run_dir="runs/example_hj",
                    num_envs=64, eval_episodes=64)
ap.add_argument("--gif", help="write a GIF of one trained episode with its graph here")
ap.add_argument("--gif-from", help="only draw the GIF (--gif) from this run or model folder")
ap.add_argument("--gif-round", type=int, default=0, help="communication round drawn")
ap.add_argument("--gif-seed", type=int, default=7, help="seed of the GIF's episode (7: five cars)")
ap.add_argument("--p-arrive", type=float, default=0.03, help="arrival probability per entry and step")
ap.add_argument("--head-hidden", type=int, default=0,
                help="a tanh layer of this width before MAGIC's heads (0: the paper's linear heads)")
ap.add_argument("--teacher", default="highway_yield",
                help="teacher to warm-start from ('none': reinforcement learning alone)")
ap.add_argument("--pretrain-steps", type=float, default=TEACHER["teacher_pretrain_steps"],
                help="env steps of cloning alone, the teacher driving every car")
ap.add_argument("--bc-coef", type=float, default=TEACHER["bc_coef"], help="cloning weight")
ap.add_argument("--bc-decay-steps", type=float, default=TEACHER["bc_decay_steps"],
                help="env steps after the pre-training over which the cloning weight goes to 0")
ap.add_argument("--dagger-beta", type=float, default=TEACHER["dagger_beta"],
                help="probability that the teacher's action is executed, after the pre-training")
ap.add_argument("--dagger-decay-steps", type=float, default=TEACHER["dagger_beta_decay_steps"],
                help="env steps over which that probability goes to 0")
args = ap.parse_args()


def graph_gif(policy, path: str, seed: int, round_: int, env_options: dict) -> None:
    """One greedy episode of ``policy`` on a 300 px junction with its learned graph drawn on."""
    from PIL import Image, ImageDraw

    from magicgnn.envs import make
    from magicgnn.rl.evaluate import record_episode
    from magicgnn.runs.plotting import save_gif

    env = make("highway_junction", num_envs=1, seed=seed, **{**env_options, "render_size": 300})
    pixels = []  # car centres of each frame, taken as record_episode renders it
    render = env.render

    def render_and_locate(mode="rgb_array", index=0):
        pixels.append(env.render_pixels(index))
        return render(mode, index)

    env.render = render_and_locate
    ep = record_episode(policy, env, seed=seed, deterministic=True, frames=True)
    frames = []
    for frame, px, adj, alive in zip(ep["frames"], pixels, ep["graphs"], ep["alive"]):
        img = Image.fromarray(frame)
        draw = ImageDraw.Draw(img)
        edges = adj[round_] * alive[:, None] * alive[None, :]  # [receiver, sender]
        for r, s_ in zip(*np.nonzero(edges)):
            if r == s_:
                continue
            (x0, y0), (x1, y1) = px[s_], px[r]
            draw.line([(x0, y0), (x1, y1)], fill=(40, 40, 40), width=1)
            mx, my = x0 + 0.8 * (x1 - x0), y0 + 0.8 * (y1 - y0)  # the receiver's end
            draw.line([(mx, my), (x1, y1)], fill=(220, 30, 30), width=3)
        frames.append(np.asarray(img))
    legend = env.render_legend() + (("message: sender - receiver (red end)", (220, 30, 30)),)
    save_gif(frames, path, fps=4, legend=legend,
             title=f"MAGIC, learned graph round {round_}, {'success' if ep['success'] else 'crash'}")
    env.close()
    print(f"wrote {path} ({len(frames)} frames)")


if args.gif_from:
    from magicgnn.runs import load_trained

    if not args.gif:
        ap.error("--gif-from needs --gif PATH")
    spec, _, policy, _ = load_trained(args.gif_from, 1, args.gif_seed)
    graph_gif(policy, args.gif, args.gif_seed, args.gif_round, spec["env_options"])
    raise SystemExit(0)

start_cpu, start_wall = time.process_time(), time.perf_counter()
torch.set_num_threads(args.threads)
total = int(args.total_steps)
teaching = {} if args.teacher == "none" else dict(
    teacher=args.teacher, teacher_pretrain_steps=int(args.pretrain_steps), bc_coef=args.bc_coef,
    bc_decay_steps=int(args.bc_decay_steps) or None, dagger_beta=args.dagger_beta,
    dagger_beta_decay_steps=int(args.dagger_decay_steps) or None)
run = from_preset("highway_junction", num_envs=args.num_envs, seed=args.seed, **teaching,
                  env_options=dict(p_arrive=args.p_arrive),
                  policy_options=dict(head_hidden=args.head_hidden) if args.head_hidden else None,
                  eval_envs=min(64, args.eval_episodes), eval_seed=1234, total_steps=total,
                  lr_decay_steps=total, entropy_coef_decay_steps=total,  # settle at the end
                  num_minibatches=min(2, args.num_envs))  # minibatches split the envs
# evaluate, train (logs, checkpoint and run.json in --run-dir), evaluate on the same episodes
result = train_and_compare(run.env, run.policy, run.config, run.test_env,
                           episodes=args.eval_episodes, seed=1234, run_dir=args.run_dir,
                           run_spec=run.run_spec, force=True)  # an example starts over in its folder
print(comparison_line(run.preset.env, result, ("success", "episodic_return")))


def per_episode(r) -> str:
    e = r.events
    return (f"crashed {e.get('collisions', math.nan):.2f}, timed out {e.get('timeouts', math.nan):.2f}, "
            f"through {e.get('exits', math.nan):.2f}")


print(f"cars per episode: before {per_episode(result.before)} | after {per_episode(result.after)}")
greedy = evaluate(run.policy, run.test_env, episodes=args.eval_episodes, deterministic=True, seed=1234)
print(f"greedy after: success {greedy.success:.2f}, {per_episode(greedy)}")
success = read_metrics(args.run_dir)["charts/success"]
tail = [s for s in success[int(0.8 * len(success)):] if not math.isnan(s)]  # updates with episodes
if tail:
    print(f"training success over the last 20% of updates: mean {sum(tail) / len(tail):.2f}, "
          f"min {min(tail):.2f} ({len(tail)} updates with finished episodes)")
print(f"CPU time {time.process_time() - start_cpu:.0f} s, wall {time.perf_counter() - start_wall:.0f} s")
if args.gif:
    graph_gif(run.policy, args.gif, args.gif_seed, args.gif_round, run.run_spec["env_options"])
