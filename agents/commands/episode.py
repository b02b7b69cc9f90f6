"""``active-fls episode``: play one test episode with one agent, print what happened, optionally record it.

The episode is the one ``--seed`` draws under the evaluation protocol (test sectors; with
``--perturbed`` every look shows a perturbed draw). ``--rerun FILE.rrd`` writes a rerun recording
of it (agents.recording; docs/rerun.md says how to open one): the path must end in ``.rrd`` and may
replace only an earlier recording, never another file (exit code 2, naming the path).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from agents.commands.common import POSITIVE, SEED, add_cnn_dir, add_data_dir, add_source, source_table
from models.paths import DEFAULT_POLICY_ROOT, cnn_checkpoint
from models.protocol import VIEWPOINT_RADIUS_M

def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("episode", help="play (and optionally record) one test episode",
                                   description=__doc__.splitlines()[0])
    add_source(parser)
    parser.add_argument("--agent", required=True, help="agent name (agents/policies/registry.py)")
    parser.add_argument("--seed", type=SEED, default=0, help="draws the episode and seeds the agent")
    parser.add_argument("--rerun", type=Path, default=None, metavar="FILE.rrd", help="write a rerun recording here (must end in .rrd; replaces only a recording)")
    parser.add_argument("--policy", type=Path, default=None, metavar="DIR",
                        help=f"trained policy folder (default for PPO agents: {DEFAULT_POLICY_ROOT}/AGENT)")
    add_cnn_dir(parser)
    add_data_dir(parser)
    parser.add_argument("--perturbed", action="store_true", help="the perturbed condition (occlusion + jitter)")
    parser.add_argument("--radius-m", type=POSITIVE, default=VIEWPOINT_RADIUS_M, help="radius of the viewpoint circle")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from agents.env import ActiveFLSEnv
    from models.threads import set_torch_threads
    from agents.policies.registry import POLICY_AGENTS, check_agent_name, make_agent
    from agents.policies.base import AgentContext
    from agents.episode import play_episode
    from agents.recording.files import RecordingWriteError, check_recording_target, check_writable_dir, record_episode
    from agents.recording.images import TurntableImages
    from agents.recording.log import EpisodeMetadata
    from models.look_table_builder import load_or_build_look_table
    from sonar_render import ARIS_EXPLORER_3000

    set_torch_threads(1)
    check_agent_name(args.agent, () if args.policy is None else (args.agent,))
    try:
        if args.rerun is not None:  # before the long part: a wrong path fails at once
            check_recording_target(args.rerun)
            check_writable_dir(Path(args.rerun).parent)
        table = source_table(args) or load_or_build_look_table(args.cnn, data_dir=args.data_dir, progress=True)
        base_name = args.agent.partition("@")[0]
        policy_dir = args.policy or (DEFAULT_POLICY_ROOT / base_name if base_name in POLICY_AGENTS else None)
        agent = make_agent(args.agent, AgentContext(table=table, radius_m=args.radius_m, policy_dir=policy_dir))
        condition = "perturbed" if args.perturbed else "clean"
        env = ActiveFLSEnv(table, partition="test", perturbed_probability=1.0 if args.perturbed else 0.0,
                           radius_m=args.radius_m, **agent.env_options)
        spec = env.sample_episode(np.random.default_rng(args.seed))
        if args.rerun is None:
            record = play_episode(env, agent, spec, args.seed)
        else:
            metadata = EpisodeMetadata(agent=args.agent, seed=args.seed, source=args.source, condition=condition,
                                       checkpoint=str(cnn_checkpoint(args.cnn)),
                                       policy_dir=None if policy_dir is None else str(policy_dir), table_key=table.key)
            record = record_episode(args.rerun, env, agent, spec, args.seed, metadata, ARIS_EXPLORER_3000,
                                    TurntableImages(table))
    except RecordingWriteError as error:
        print(f"active-fls episode: error: {error}", file=sys.stderr)
        return 2
    names = table.class_names
    print(f"{args.agent} seed {args.seed} ({condition}): true {names[record.label]}, {len(record.looks)} looks, "
          f"decision {names[record.prediction]}, {'correct' if record.correct else 'wrong'}, "
          f"path {record.path_length_m:.2f} m" + ("" if args.rerun is None else f"; recording {args.rerun}"))
    return 0
