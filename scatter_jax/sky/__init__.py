"""sky"""

from ._background import HosekWilkieSky as HosekWilkieSky
from ._background import spectral_resampling as spectral_resampling
