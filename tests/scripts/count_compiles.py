"""Run phctl commands in this fresh process, one after another (separated by ``++``); print, as
JSON on the last line, the largest exit code, the XLA programs they compiled (from JAX's compile
log, one entry per compilation) and, in ``per_command``, the programs each one compiled.

JAX's compile log names a program whether XLA compiled it or it came from the persistent
cache; ``cache_requests`` and ``cache_hits`` (JAX's monitoring events) tell the two apart: with
a cache directory set (``JAX_COMPILATION_CACHE_DIR``, read when jax is imported, so set it in
the environment), every request that is not a hit was compiled by XLA. ``traced`` names the
functions JAX traced: a program phctl finds in its own store of executables
(phctl/_runtime/stored.py) is neither traced nor compiled."""

import json
import logging
import sys

import jax

PREFIX = "Finished XLA compilation of "
TRACED = "Finished tracing "
programs: list[str] = []
traced: list[str] = []  # the programs traced (a stored program found again is not: phctl/_runtime/stored.py)


class Compilations(logging.Handler):
    def emit(self, record: logging.LogRecord) -> None:
        message = record.getMessage()
        if message.startswith(PREFIX):
            programs.append(message[len(PREFIX) :].split(" in ")[0])
        elif message.startswith(TRACED):
            traced.append(message[len(TRACED) :].split(" for ")[0])


jax.config.update("jax_log_compiles", True)
logging.getLogger("jax").addHandler(Compilations())
events = {"/jax/compilation_cache/compile_requests_use_cache": 0, "/jax/compilation_cache/cache_hits": 0}


def count(event: str, **_) -> None:
    if event in events:
        events[event] += 1


jax.monitoring.register_event_listener(count)

from phctl.cli import main  # noqa: E402

commands: list[list[str]] = [[]]
for arg in sys.argv[1:]:
    if arg == "++":
        commands.append([])
    else:
        commands[-1].append(arg)
codes, per_command = [], []
for command in commands:
    before = len(programs)
    codes.append(main(command))
    per_command.append(programs[before:])
requests, hits = events.values()
summary = {"code": max(codes), "codes": codes, "programs": programs, "per_command": per_command, "traced": traced}
print(json.dumps({**summary, "cache_requests": requests, "cache_hits": hits}))
