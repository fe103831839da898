"""The ``pss`` command: dispatch only.

``pss <command> ...`` imports only that command's module: the command table below names each
one's config type and handler by module path, and ``pss --help`` lists them without importing
torch or a simulator. Each command's CLI is derived from its typed dataclass (tyro), so
``pss <command> --help`` documents every field with its default. Every error a user can cause
ends in one line, ``pss: error: ...``, and exit code 2.
"""

from __future__ import annotations

import contextlib
import importlib
import io
import sys
from dataclasses import dataclass
from typing import Any

USAGE = "usage: pss [-h] [--version] COMMAND ..."


@dataclass(frozen=True)
class Command:
    """A subcommand: ``module:Type`` of its config (or ``module:function`` returning it) and
    ``module:function`` of its handler (config -> exit code or None)."""

    config: str
    handler: str
    help: str


COMMANDS: dict[str, Command] = {
    "demo": Command(
        "pss.experiments.demo:DemoConfig",
        "pss.experiments.demo:run_demo_command",
        "The whole path on the built-in Fetch base: eval, probe, PSS-SAC, eval, table.",
    ),
    "demos": Command(
        "pss.scripted.collect:DemosConfig",
        "pss.scripted.collect:run_demos_command",
        "Collect scripted demonstrations from six operators of mixed skill.",
    ),
    "convert-robomimic": Command(
        "pss.data.robomimic_hdf5:ConvertConfig",
        "pss.data.robomimic_hdf5:run_convert_command",
        "Convert a RoboMimic HDF5 file to DPPO's npz layout.",
    ),
    "pretrain": Command(
        "pss.generators.pretrain:PretrainConfig",
        "pss.generators.pretrain:run_pretrain_command",
        "Train a diffusion or flow base on a DPPO-format dataset.",
    ),
    "info": Command(
        "pss.generators.info:InfoArgs",
        "pss.generators.info:run_info",
        "Describe a generator checkpoint.",
    ),
    "eval": Command(
        "pss.experiments.evaluate:EvalArgs",
        "pss.experiments.evaluate:run_eval_command",
        "Evaluate a frozen base or a training run.",
    ),
    "probe": Command(
        "pss.experiments.probe:ProbeConfig",
        "pss.experiments.probe:run_probe_cli",
        "Measure the decoder-response spectrum and write a steering basis.",
    ),
    "train": Command(
        "pss.learning.presets:preset_union",
        "pss.experiments.runner:run_train_command",
        "Online SAC on the latent (PSS or full) from a named preset.",
    ),
    "sweep": Command(
        "pss.experiments.sweep:SweepArgs",
        "pss.experiments.sweep:run_sweep_command",
        "Run a named sweep (presets x seeds x overrides) locally or on Ray; resumable.",
    ),
    "report": Command(
        "pss.experiments.report:ReportArgs",
        "pss.experiments.report:run_report_command",
        "The paper's tables and figures (report.md, report.html) from run or sweep folders.",
    ),
    "robot": Command(
        "pss.robot.args:robot_union",
        "pss.robot.commands:run_robot_command",
        "The robot learning system on a simulated or plugged-in robot: train, deploy, report.",
    ),
    "serve": Command(
        "pss.remote.server:ServeArgs",
        "pss.remote.server:run_serve",
        "Serve a frozen generator over websockets (msgpack) for robots and remote clients.",
    ),
}

CHOICES = {"train": "pss.learning.presets:PRESETS", "robot": "pss.robot.args:ROBOT_COMMANDS"}
"""Commands whose first argument picks a subcommand: the names they accept."""


def _load(spec: str) -> Any:
    module, name = spec.split(":")
    return getattr(importlib.import_module(module), name)


def _help() -> str:
    width = max(len(n) for n in COMMANDS)
    lines = [
        USAGE,
        "",
        "PSS: Principal Steering Subspaces for frozen generative robot policies.",
        "",
        "commands:",
    ]
    lines += [f"  {name:<{width}}  {c.help}" for name, c in COMMANDS.items()]
    lines += ["", "`pss COMMAND --help` documents every option of a command."]
    return "\n".join(lines)


def _error(msg: str) -> int:
    print(f"pss: error: {msg}", file=sys.stderr)
    return 2


def _one_line(text: str) -> str:
    """tyro's parse error (a box on a terminal, plain rows elsewhere) as one line: its message
    and, if any, its first suggestion."""
    import re

    text = re.sub(r"\x1b\[[0-9;?]*[A-Za-z]", "", text)  # colours, when the console had them
    rows = [raw.strip().strip("│╭╮╰╯").strip() for raw in text.splitlines()]
    rows = [r for r in rows if r]

    def rule(r: str) -> bool:
        return set(r) <= set("─-")

    if rows and (rows[0].startswith("─") or (len(rows) > 1 and rule(rows[1]))):
        rows = rows[1:]  # the title ("Value error"), a box's top edge or above a rule
    body = [r for r in rows if not rule(r) and not r.startswith("For full helptext")]
    if not body:
        return "invalid arguments"
    msg = body[0]
    if msg.startswith("Missing from") or msg.startswith("Required"):
        # name what is missing: the option rows (``--out PATH``), their help lines left out
        missing = [r for r in body[1:] if r.startswith("-") or r.isupper()]
        if missing:
            msg = f"missing required option(s): {', '.join(missing)}"
    if "Perhaps you meant:" in body:
        i = body.index("Perhaps you meant:")
        if i + 1 < len(body):
            msg += f" (perhaps you meant {body[i + 1].split()[0]})"
    return msg


PINNED_NUMERICS = {"MKL_CBWR": "COMPATIBLE", "ATEN_CPU_CAPABILITY": "avx2"}
"""What ``pss demo`` pins on x86 before torch loads (docs/demo.md): MKL's conditional numerical
reproducibility mode and torch's AVX2 kernels, the settings under which the behaviour reference
gave byte-identical runs on AMD (AVX-512) and AVX2 machines. Without them MKL and ATen pick
kernels by processor, and the demo's SAC updates differ in the last digits between machines."""


def pin_numerics(environ: dict[str, str], torch_loaded: bool, machine: str) -> dict[str, str]:
    """The settings of :data:`PINNED_NUMERICS` to add to ``environ``: none once torch is loaded
    (too late to matter), off x86, or for a setting the user chose."""
    if torch_loaded or machine.lower() not in ("x86_64", "amd64"):
        return {}
    return {k: v for k, v in PINNED_NUMERICS.items() if k not in environ}


def _stdout_gone() -> bool:
    """The reader of this process's stdout has closed it (a pipe with no reader reports POLLERR)."""
    try:
        import select

        poll = select.poll()
        poll.register(sys.stdout.fileno(), select.POLLOUT)
        return any(ev & (select.POLLERR | select.POLLHUP) for _, ev in poll.poll(0))
    except (AttributeError, OSError, ValueError):  # no poll (Windows) or no real stdout
        return False


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(_help(), file=sys.stdout if argv else sys.stderr)
        return 0 if argv else 2
    if argv[0] == "--version":
        import pss

        print(f"pss {pss.__version__}")
        return 0
    name = argv[0]
    if name not in COMMANDS:
        return _error(f"unknown command '{name}'; known commands: {', '.join(COMMANDS)}")
    cmd = COMMANDS[name]
    if name == "demo":
        import os
        import platform

        os.environ.update(
            pin_numerics(dict(os.environ), "torch" in sys.modules, platform.machine())
        )
    try:
        if name in CHOICES and len(argv) > 1 and not argv[1].startswith("-"):
            known = _load(CHOICES[name])
            if argv[1] not in known:
                what = "preset" if name == "train" else "robot command"
                return _error(f"unknown {what} '{argv[1]}'; known: {', '.join(known)}")
        config_type = _load(cmd.config)
        if callable(config_type) and not isinstance(config_type, type):
            config_type = config_type()
        import tyro

        err = io.StringIO()
        try:
            with contextlib.redirect_stderr(err):
                cfg = tyro.cli(config_type, prog=f"pss {name}", description=cmd.help, args=argv[1:])
        except SystemExit as e:
            if e.code in (0, None):
                return 0
            return _error(f"{_one_line(err.getvalue())}; see `pss {' '.join(argv[:1])} --help`")
        from pss.utils.fields import check_ranges

        check_ranges(cfg)  # every numeric option against the range its --help states
        if any(":" in str(getattr(cfg, f, None) or "") for f in ("task", "sim")):
            # a task of your own (gym:ENV_ID, module:factory): pss.envs installs the resolver
            import pss.envs  # noqa: F401
        if name != "sweep":  # the sweep installs its own stop (it forwards it to its runs)
            import signal

            from pss.utils import stopping

            # SIGTERM (a `kill`, a scheduler's stop) leaves by Ctrl-C's path: workers closed,
            # lock released, one line, instead of a silent 143 and a traceback per env worker
            stopping.install((signal.SIGTERM,))
        rc = _load(cmd.handler)(cfg)
        sys.stdout.flush()  # inside the try: a reader gone by now is met here, not at exit
    except BrokenPipeError:
        if not _stdout_gone():
            raise  # a dead worker's pipe or a socket: a real failure
        # `pss info --json | head`: the reader left; not an error of ours, and no traceback
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    except KeyboardInterrupt:
        from pss.utils import stopping

        if stopping.requested() and stopping.signal_name() == "SIGTERM":
            print("pss: stopped by SIGTERM; rerun the same command to resume", file=sys.stderr)
            return 143
        print("pss: interrupted; rerun the same command to resume", file=sys.stderr)
        return 130
    except Exception as e:  # noqa: BLE001 - PSS errors are one line; others are bugs: re-raise
        from pss.errors import PSSError

        if isinstance(e, PSSError):
            return _error(str(e).splitlines()[0] if str(e) else type(e).__name__)
        raise
    return int(rc or 0)


if __name__ == "__main__":
    sys.exit(main())
