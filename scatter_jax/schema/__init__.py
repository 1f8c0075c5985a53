"""schema"""

from ._schema import REQUIRED as REQUIRED
from ._schema import SceneError as SceneError
from ._schema import Section as Section
from ._schema import describe as describe
from ._schema import join_key_path as join_key_path
from ._schema import set_key_path as set_key_path
from ._schema import split_key_path as split_key_path
