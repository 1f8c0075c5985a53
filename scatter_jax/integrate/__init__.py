"""integrate"""

from ._march import MAX_RAY_LENGTH_M as MAX_RAY_LENGTH_M
from ._march import light_transmittance as light_transmittance
from ._march import march_ray as march_ray
from ._pathtrace import DEFAULT_CHUNK_LANES as DEFAULT_CHUNK_LANES
from ._pathtrace import DEFAULT_PATHS_PER_LANE as DEFAULT_PATHS_PER_LANE
from ._pathtrace import MAJORANT_PIECES as MAJORANT_PIECES
from ._pathtrace import MAX_BOUNCES_CAP as MAX_BOUNCES_CAP
from ._pathtrace import MAX_STEPS as MAX_STEPS
from ._pathtrace import RUSSIAN_ROULETTE_START as RUSSIAN_ROULETTE_START
from ._pathtrace import pathtrace as pathtrace
from ._pathtrace import pathtrace_layers as pathtrace_layers
from ._pathtrace import rotate_to as rotate_to
from ._pathtrace import sample_hg_cos as sample_hg_cos
from ._pathtrace import sample_phase_cos as sample_phase_cos
from ._pathtrace import sample_rayleigh_cos as sample_rayleigh_cos
from ._pathtrace import trace_count as trace_count
from ._pathtrace import trace_rays as trace_rays
