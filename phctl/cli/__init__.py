"""The phctl command line: one thin module per subcommand; errors handled in ``app.main``."""

from .app import app as app
from .app import main as main
from .app import run as run
