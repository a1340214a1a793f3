"""Rolling-shutter correction: event representations, the physics-only baseline, the EvUnroll network,
its training (`inference.train`), TorchScript export (`inference.export`) and `Unroller`, which runs an
exported model; `Unroller.load()` with no path loads the bundled `inference/models/evunroll-small.pt`."""

from drivers.lazy import lazy_exports

# Imported on first use (drivers.lazy): importing the package stays cheap.
_EXPORTS = {
    "Unroller": "inference.unroller",
}

__all__ = ["Unroller"]

__getattr__ = lazy_exports(__name__, _EXPORTS)
