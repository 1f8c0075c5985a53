"""fitting: running scatter_jax backwards — residuals between renders and targets (and, as it grows,
solvers and uncertainty)."""

from .residuals import relative_rmse as relative_rmse
from .residuals import residuals as residuals
