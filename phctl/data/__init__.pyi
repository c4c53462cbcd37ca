# phctl.data's public names, listed once (``__init__.py`` loads each on first use).

from ._range import RANGES as RANGES
from ._range import check_range as check_range
from ._sampling import sample_transitions as sample_transitions
from ._sampling import sample_windows as sample_windows
from ._sampling import window_transitions as window_transitions
from ._saturation import PLATEAU_SAMPLES as PLATEAU_SAMPLES
from ._saturation import Plateau as Plateau
from ._saturation import clip_mask as clip_mask
from ._saturation import plateaus as plateaus
from ._trajectories import Trajectories as Trajectories
from ._trajectories import window_starts as window_starts
