"""Blueprint pieces shared by the training and live layouts."""

from __future__ import annotations

import rerun.blueprint as rrb
from rerun.encodings import TensorDimensionIndexSelection, TensorDimensionSelection

# Okabe-Ito, in an order that keeps the first three units far apart.
UNIT_PALETTE = ((230, 159, 0), (86, 180, 233), (0, 158, 115), (240, 228, 66), (0, 114, 178), (213, 94, 0),
                (204, 121, 167))


def unit_colors(num_units: int) -> list[tuple[int, int, int]]:
    return [UNIT_PALETTE[d % len(UNIT_PALETTE)] for d in range(num_units)]


def representation_tensor_views(path: str, layer: int, num_units: int, what: str,
                                colormap: str = "Spectral") -> list[rrb.TensorView]:
    """One TensorView per unit of a (unit, channel, height, width) tensor: the unit fixed, a channel slider,
    nearest-neighbour magnification (a 2x3 map would otherwise blur into one blob)."""
    return [
        rrb.TensorView(
            origin=path,
            name=f"L{layer} unit {unit} {what}",
            slice_selection=rrb.TensorSliceSelection(
                width=TensorDimensionSelection(dimension=3),
                height=TensorDimensionSelection(dimension=2),
                indices=[TensorDimensionIndexSelection(dimension=0, index=unit),
                         TensorDimensionIndexSelection(dimension=1, index=0)],
                slider=[1],
            ),
            scalar_mapping=rrb.TensorScalarMapping(mag_filter="Nearest", colormap=colormap),
            view_fit="Fill",
        )
        for unit in range(num_units)
    ]
