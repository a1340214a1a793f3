"""Rolling-shutter correction: event representations, the physics-only baseline, and (to come) the
EvUnroll network, its training, TorchScript export and the bundled model behind `Unroller`."""
