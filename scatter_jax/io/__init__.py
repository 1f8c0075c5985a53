"""io"""

from ._images import PathLike as PathLike
from ._images import atomic_write as atomic_write
from ._images import auto_exposure as auto_exposure
from ._images import read_exr as read_exr
from ._images import read_image as read_image
from ._images import to_srgb8 as to_srgb8
from ._images import tonemap as tonemap
from ._images import write_exr as write_exr
from ._images import write_png as write_png
from ._images import write_srgb8_png as write_srgb8_png
