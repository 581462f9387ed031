"""OOD detection at deployment: the detector interface and the shipped detectors, the conformal band and
alarm, Grad-CAM, heatmap bins, the OOD-aware policy."""
