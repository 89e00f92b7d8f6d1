"""``a3cqp``: one command line with a sub-command per service and per job.

Each sub-command is registered here with its module; the module's ``add_arguments(parser)``
declares its flags and its ``main(args)`` runs it; its optional ``prepare(args)`` is the work a
warm standby of the service does ahead of need (:mod:`services.common.standby`: imports that
``main`` defers, nothing on the bus).  Modules are imported only when their sub-command runs, so
``a3cqp --help`` stays fast.
"""

from __future__ import annotations

import os

# One BLAS thread per process: the services' matrices are tiny and the machine has few cores.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse  # noqa: E402
import importlib  # noqa: E402
import importlib.util  # noqa: E402
import logging  # noqa: E402
import sys  # noqa: E402

# name -> (module, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "up": ("services.launcher.cli", "start the whole stack from deploy/compose.yaml"),
    "down": ("services.launcher.cli", "stop a stack started by `a3cqp up`"),
    "ps": ("services.launcher.cli", "list the services of a running stack"),
    "logs": ("services.launcher.cli", "print the log of one service of a running stack"),
    "router": ("services.common.router_cli", "run a Zenoh router (from the eclipse-zenoh package)"),
    "alive": ("services.common.router_cli", "exit 0 when a service's liveliness token is on the bus"),
    "secure": ("services.security.setup", "the secured profile: CA, one identity per process, ACL"),
    "sim": ("services.sim.node", "the PyBullet simulator of the Panda (1 kHz)"),
    "controller": ("services.controller.node", "the weighted QP controller (1 kHz)"),
    "franka-sim": ("services.franka_sim.node", "franka-sim: a server speaking the FR3's FCI protocol"),
    "ftsensor": ("services.ftsensor.node", "an ATI Net F/T force/torque sensor on state/ft (real robot)"),
    "recover": ("services.controller.recover", "recover a real arm after a fault, holding its pose"),
    "agent": ("services.agents.node", "one per-axis adaptation agent (100 Hz)"),
    "operator": ("services.operator.node", "scripted operator forces on link 7"),
    "job": ("services.job.node", "a job sequencer: peg-in-hole or polishing"),
    "eval": ("evaluation.evaluate", "evaluation campaigns (Table VI)"),
    "dashboard": ("services.dashboard.node", "the Viser web dashboard"),
    "record": ("services.recorder.record", "record the bus into an MCAP file"),
    "replay": ("services.recorder.replay", "replay an MCAP file onto the bus"),
    "report": ("services.recorder.report", "figures and tables from an MCAP file"),
    "train": ("training.cli", "train the adaptation policy (TorchRL A2C)"),
    "policy-eval": ("training.cli", "score a policy against the baselines on held-out scenarios"),
    "rollout-worker": ("training.rollouts", "run training environments and publish rollouts"),
    "tune": ("training.tune", "genetic-algorithm tuning of the A2C hyper-parameters"),
}


# (command, --mode) -> the module whose ``main(args)`` runs it instead: a mode that belongs to a
# higher layer (the agent's training mode is the trainer's rollout worker, torch included).
MODE_MODULES: dict[tuple[str, str], str] = {("agent", "train"): "training.agent_worker"}

# Commands whose module parses its own arguments: ``function(argv)`` gets what follows the name.
PASSTHROUGH: dict[str, str] = {"train": "train_main", "policy-eval": "evaluate_main"}


def _available() -> dict[str, tuple[str, str]]:
    """The sub-commands whose module is present in this installation."""
    found = {}
    for name, (module, help_text) in COMMANDS.items():
        try:
            present = importlib.util.find_spec(module) is not None
        except ModuleNotFoundError:
            present = False
        if present:
            found[name] = (module, help_text)
    return found


def _selected(argv: list[str]) -> str | None:
    """The sub-command named on the command line (the first word that is one)."""
    return next((word for word in argv if word in COMMANDS), None)


def build_parser(argv: list[str]) -> argparse.ArgumentParser:
    """The parser; only the selected sub-command's module is imported (heavy libraries wait)."""
    parser = argparse.ArgumentParser(prog="a3cqp", description=__doc__.splitlines()[0])
    parser.add_argument("--config", help="configuration file (default: $A3CQP_CONFIG or the shipped one)")
    parser.add_argument("--log-level", default="INFO", choices=("DEBUG", "INFO", "WARNING", "ERROR"))
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    selected = _selected(argv)
    for name, (module_name, help_text) in _available().items():
        cmd = sub.add_parser(name, help=help_text, description=help_text)
        if name != selected or name in PASSTHROUGH:
            continue
        module = importlib.import_module(module_name)
        suffix = name.replace("-", "_")
        adder = getattr(module, f"add_{suffix}_arguments", None) or module.add_arguments
        adder(cmd)
        cmd.set_defaults(run=getattr(module, f"main_{suffix}", None) or module.main)
    return parser


def main(argv: list[str] | None = None) -> int:
    from services.common.lifecycle import die_with_spawner

    die_with_spawner()  # a service of `a3cqp up` stops when its launcher dies, however it dies
    argv = sys.argv[1:] if argv is None else list(argv)
    selected = _selected(argv)
    if selected in PASSTHROUGH and selected in _available():
        module = importlib.import_module(COMMANDS[selected][0])
        return int(getattr(module, PASSTHROUGH[selected])(argv[argv.index(selected) + 1:]) or 0)
    parser = build_parser(argv)
    args = parser.parse_args(argv)
    logging.basicConfig(level=args.log_level, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    if not getattr(args, "run", None):
        parser.print_help()
        return 2
    mode_module = MODE_MODULES.get((args.command, getattr(args, "mode", None)))
    if mode_module is not None:
        args.run = importlib.import_module(mode_module).main
    from services.common import standby
    from services.common.config import ConfigError, load_config

    if standby.standing_by():  # started ahead of need by `a3cqp up`: prepare, then wait for the word
        module, suffix = sys.modules[args.run.__module__], args.command.replace("-", "_")
        prepare = getattr(module, f"prepare_{suffix}", None) or getattr(module, "prepare", None)
        try:
            load_config(args.config)  # its sections' modules and the YAML parser, imported
            if prepare is not None:
                prepare(args)
        except ConfigError:
            pass  # main says it, once started
        if not standby.wait_for_start():
            return 0

    try:
        return int(args.run(args) or 0)
    except ConfigError as exc:
        print(f"a3cqp {args.command}: configuration error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
