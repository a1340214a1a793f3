"""Rolling-shutter correction: event representations, the physics-only baseline, the EvUnroll network,
its training (`inference.train`), TorchScript export (`inference.export`) and `Unroller`, which runs an
exported model; `Unroller.load()` with no path loads the bundled `inference/models/evunroll-small.pt`."""

from inference.unroller import Unroller as Unroller

__all__ = ["Unroller"]
