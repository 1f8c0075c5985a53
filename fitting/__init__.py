"""fitting: running scatter_jax backwards — fit β, g, ρ (and an exposure) so renders match targets."""

from .fit import FitResult as FitResult
from .fit import View as View
from .fit import fit as fit
from .fit import fit_views as fit_views
from .residuals import relative_rmse as relative_rmse
from .residuals import residuals as residuals
from .uncertainty import LogPosterior as LogPosterior
from .uncertainty import Noise as Noise
