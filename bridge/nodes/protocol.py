"""The line protocol between the launcher and the node processes it starts, and their exit codes.

Each node (``formation agent``, ``formation autopilot``) talks to the launcher that started it over
its standard streams, one line a message: it says what it does on stdout (``Said``), and an agent
started with ``--go-stdin`` / ``--control-stdin`` reads the launcher's orders on stdin (``Order``).
Both sides import this module, so a word is defined once; the line formats are in each member's
comment. stderr is the node's log and carries no protocol.

    node -> launcher                          launcher -> agent
    READY label=K            (agent)          GO <epoch_unix_s>     the swarm's t = 0
    READY sysid=.. ports..   (autopilot)      UNTIL <step>|end      lockstep: run up to <step>
    ENGAGED                                   QUERY                 answer with one STATE line
    PROGRESS <k> <n>
    PAUSED <k>
    STATE <json>
    DONE | STOPPED | FAILED controller
"""
from __future__ import annotations

import enum
import signal


class Said(str, enum.Enum):
    """The first word of a line a node prints on stdout."""
    READY = "READY"          # started, linked, waiting for GO (agent: "READY label=K"; autopilot: its ports)
    ENGAGED = "ENGAGED"      # the agent's vehicle is in OFFBOARD and the agent steps
    PROGRESS = "PROGRESS"    # "PROGRESS k n": step k of n done (a few times a second)
    PAUSED = "PAUSED"        # "PAUSED k": held before step k by UNTIL (lockstep)
    STATE = "STATE"          # "STATE {json}": the answer to QUERY (bridge/cli/agent.py state_of)
    DONE = "DONE"            # the run's last step is done
    STOPPED = "STOPPED"      # stopped before the end (a signal, or stdin closed before GO)
    FAILED = "FAILED"        # "FAILED controller": the user's controller raised; exit ExitCode.CONTROLLER_FAILED


class Order(str, enum.Enum):
    """The first word of a line the launcher writes to an agent's stdin."""
    GO = "GO"                # "GO <epoch_unix_s>": engage; the swarm's t = 0 is at that wall time
    UNTIL = "UNTIL"          # "UNTIL <step>" or "UNTIL end": lockstep steps allowed before the next hold
    QUERY = "QUERY"          # answer one STATE line


FAILED_CONTROLLER = f"{Said.FAILED.value} controller"
UNTIL_END = "end"  # "UNTIL end": no more holds, run to the last step


def go_line(epoch_unix_s: float) -> str:
    """The GO order: the swarm's t = 0 at that wall time (repr: the exact float goes across)."""
    return f"{Order.GO.value} {epoch_unix_s!r}"


def until_line(step: int | None) -> str:
    """The UNTIL order: take the steps before ``step`` (None: every step left)."""
    return f"{Order.UNTIL.value} {UNTIL_END if step is None else step}"


def ready_fields(line: str) -> dict[str, str]:
    """The KEY=VALUE fields of a READY line (an autopilot's ports: offboard_port, offboard_local_port, ...)."""
    return dict(f.split("=", 1) for f in line.split()[1:] if "=" in f)


class ExitCode(enum.IntEnum):
    """How a node process ends, as its exit status says it to the launcher."""
    OK = 0                   # ran to the end, or stopped when asked
    ERROR = 1                # a clear error, named on stderr
    USAGE = 2                # bad command line or scenario (argparse's code)
    CONTROLLER_FAILED = 4    # the agent's controller raised: the launcher stops the run
    KILLED = 128 + signal.SIGKILL  # 137: died as SIGKILL kills (a scheduled lockstep "kill" fault does this itself)
