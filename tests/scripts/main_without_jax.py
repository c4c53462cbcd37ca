"""Run phctl.cli.main on each argument list given (one JSON array per argument) in this fresh
process; print, as JSON on the last line, their exit codes and whether JAX was imported."""

import json
import sys

from phctl.cli import main

codes = [main(json.loads(arg)) for arg in sys.argv[1:]]
print(json.dumps({"codes": codes, "jax_imported": "jax" in sys.modules}))
