"""Rolling-shutter correction: event representations, the physics-only baseline, the EvUnroll network,
its training (`inference.train`), TorchScript export (`inference.export`) and `Unroller`, which runs an
exported model. No model is bundled yet (see the issue notes): `Unroller.load()` says so."""

from inference.unroller import Unroller as Unroller

__all__ = ["Unroller"]
