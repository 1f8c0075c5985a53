"""pipeline"""

from ._batch import render_batch as render_batch
from ._render import default_chunk_rays as default_chunk_rays
from ._render import exr_attributes as exr_attributes
from ._render import render as render
from ._render import render_layers as render_layers
from ._render import render_metadata as render_metadata
from ._render import trace_count as trace_count
from ._sequence import MAX_FRAMES as MAX_FRAMES
from ._sequence import check_sky as check_sky
from ._sequence import render_sequence as render_sequence
from ._sequence import scene_at as scene_at
from ._sequence import scene_clock as scene_clock
from ._sequence import sequence_hours as sequence_hours
