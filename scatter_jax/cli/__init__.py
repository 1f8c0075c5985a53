"""cli"""

from ._args import EXIT_BAD_INPUT as EXIT_BAD_INPUT
from ._args import ArgumentParser as ArgumentParser
from ._args import run_main as run_main
from ._render import main as main
from ._render import run as run
from ._time import PREVIEW_SUFFIXES as PREVIEW_SUFFIXES
from ._time import add_time_arguments as add_time_arguments
from ._time import apply_time_overrides as apply_time_overrides
from ._time import check_time_arguments as check_time_arguments
from ._time import fixed_exposure as fixed_exposure
from ._time import numbered as numbered
from ._time import run_sequence as run_sequence
from ._time import write_gif as write_gif
