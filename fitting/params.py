"""Fitted parameters: see `scatter_jax.parameters` (names, scene paths, smooth bounds)."""

from scatter_jax.scene._parameters import Parameter as Parameter  # noqa: F401
from scatter_jax.scene._parameters import check_start as check_start  # noqa: F401
from scatter_jax.scene._parameters import colours as colours  # noqa: F401
from scatter_jax.scene._parameters import depends_on_values as depends_on_values  # noqa: F401
from scatter_jax.scene._parameters import orders_short_of_range as orders_short_of_range  # noqa: F401
from scatter_jax.scene._parameters import range_candidates as range_candidates  # noqa: F401
from scatter_jax.scene._parameters import resolve as resolve  # noqa: F401
from scatter_jax.scene._parameters import scalar_value as scalar_value  # noqa: F401
from scatter_jax.scene._parameters import set_values as set_values  # noqa: F401
from scatter_jax.scene._parameters import structure_for_range as structure_for_range  # noqa: F401
