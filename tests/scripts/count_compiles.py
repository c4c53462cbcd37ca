"""Run one phctl command in this fresh process; print, as JSON on the last line, its exit code
and the XLA programs it compiled (from JAX's compile log, one entry per compilation)."""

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

code = main(sys.argv[1:])
print(json.dumps({"code": code, "programs": programs}))
