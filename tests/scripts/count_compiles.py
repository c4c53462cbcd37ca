"""Run phctl commands in this fresh process, one after another (separated by ``++``); print, as
JSON on the last line, the largest exit code, the XLA programs they compiled (from JAX's compile
log, one entry per compilation) and, in ``per_command``, the programs each one compiled."""

import json
import logging
import sys

import jax

PREFIX = "Finished XLA compilation of "
programs: list[str] = []


class Compilations(logging.Handler):
    def emit(self, record: logging.LogRecord) -> None:
        message = record.getMessage()
        if message.startswith(PREFIX):
            programs.append(message[len(PREFIX) :].split(" in ")[0])


jax.config.update("jax_log_compiles", True)
logging.getLogger("jax").addHandler(Compilations())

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
print(json.dumps({"code": max(codes), "codes": codes, "programs": programs, "per_command": per_command}))
