"""OOD-aware imitation policies: configs, the VIB model, training."""
