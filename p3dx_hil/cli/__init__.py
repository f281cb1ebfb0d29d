"""`p3dx-hil`: one entry point, one module per subcommand (imported only when it is used).

Each subcommand module exposes `configure(parser)` and `main(args) -> int`. A user error (bad config,
bad port, bad input) is one line on stderr and exit code 2, never a traceback.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import argparse

# Everything else is imported inside `main`, within its guard: a Ctrl-C during imports is one line too.

# name -> (module, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "run": ("p3dx_hil.cli.run", "run the formation experiment (default: two embedded emulated robots)"),
    "agent": ("p3dx_hil.cli.agent", "run one robot's agent of a formation spread over several laptops (Zenoh)"),
    "train": ("p3dx_hil.cli.train", "train the consensus actor-critic in simulation"),
    "learn": ("p3dx_hil.cli.learn", "the robots learn the controller by experience, as the paper's Sections IV-V"),
    "probe": ("p3dx_hil.cli.link", "connect to one robot and print its identity, pose, battery, SIP rate"),
    "drive": ("p3dx_hil.cli.link", "drive one robot at a fixed (v, omega) for some seconds, then stop"),
    "ports": ("p3dx_hil.cli.link", "list serial ports, /dev/serial/by-id paths first"),
    "plot": ("p3dx_hil.cli.plot", "draw the figure of a recorded run folder"),
    "replay": ("p3dx_hil.cli.replay", "decode a wire capture through the driver and the filter, as the run saw it"),
    "ros": ("p3dx_hil.cli.ros", "a ROS 1 node with RosAria's interface for one robot (a drop-in for rosaria RosAria)"),
    "export": ("p3dx_hil.cli.export", "write a run folder as a ROS 1 bag or a ROS 2 bag (MCAP), the topics of run --ros"),
}


def user_errors() -> tuple[type[BaseException], ...]:
    """The errors shown as one line (imported late: a Ctrl-C during imports is still caught)."""
    from controllers.errors import ControllersError
    from drivers.errors import P3dxError
    from p3dx_hil.config.file import ConfigError, MissingExtra

    return (ConfigError, P3dxError, ControllersError, MissingExtra)


def build_parser(argv: Sequence[str]) -> argparse.ArgumentParser:
    """Every subcommand is listed; only the one named in `argv` is imported and configured."""
    import argparse
    import importlib

    parser = argparse.ArgumentParser(
        prog="p3dx-hil", description="Hardware-in-the-loop formation control on Pioneer P3-DX robots."
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    chosen = next((a for a in argv if not a.startswith("-")), None)
    for name, (module_name, help_text) in COMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        if name == chosen:
            module = importlib.import_module(module_name)
            module.configure(p, name)
            p.set_defaults(_module=module)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Exit codes: 0 done, 1 stopped early, 2 a user's error, 130 / 143 / 129 SIGINT / SIGTERM / SIGHUP (every
    robot stopped on the way out, one line said)."""
    import signal

    from p3dx_hil.core.signals import Terminated, raising, terminating

    as_program = argv is None
    argv = list(sys.argv[1:] if argv is None else argv)
    prog = f"p3dx-hil {next((a for a in argv if not a.startswith('-')), '')}".rstrip()
    # once the answer is in, a late signal must not turn a program's exit code into death by that signal
    after = signal.SIG_IGN if as_program else None
    with raising(signal.SIGINT, KeyboardInterrupt, after=after) as heard, terminating(after=after):
        try:  # everything, imports included, so an early Ctrl-C is one line too
            import logging

            # A fault is reported once, by the line below; without a handler of ours the driver's log.error
            # would reach stderr a second time through logging's last-resort handler.
            if not logging.getLogger().handlers:
                logging.getLogger().addHandler(logging.NullHandler())
            args = build_parser(argv).parse_args(argv)
            prog = f"p3dx-hil {args.command}"
            return int(args._module.main(args) or 0)
        except KeyboardInterrupt:
            return _interrupted(prog)
        except Terminated as exc:
            return _interrupted(prog, exc)
        except SystemExit:  # argparse's --help and usage errors: not worth importing the user errors' modules
            raise
        except user_errors() as exc:
            print(f"{prog}: error: {exc}", file=sys.stderr)
            return 2
        except Exception:
            if heard:  # a Ctrl-C inside a C extension's import comes out as that import's ImportError
                return _interrupted(prog)
            raise


def _interrupted(prog: str, signalled: BaseException | None = None) -> int:
    """One line for a command a signal ended where no robot had moved yet (the run's own say more)."""
    return _signal_line(prog, signalled or KeyboardInterrupt(), "")


def signalled(command: str, exc: BaseException, what: str) -> int:
    """The one line of a command a signal ended once robots had moved (`what`: that they stopped, where the
    records are), and the shell's code for the signal."""
    return _signal_line(f"p3dx-hil {command}", exc, what)


def _signal_line(prog: str, exc: BaseException, what: str) -> int:
    from p3dx_hil.core.signals import exit_code, reason_of, uninterrupted

    how = "interrupted" if isinstance(exc, KeyboardInterrupt) else reason_of(exc)
    with uninterrupted():  # a second signal must not cut this line short
        say(f"{prog}: {how}" + (f"; {what}" if what else ""))
    return exit_code(exc)


def say(line: str) -> None:
    """A line on stderr that a closed terminal (SIGHUP) cannot turn into a traceback."""
    try:
        print(line, file=sys.stderr, flush=True)
    except OSError:
        pass

