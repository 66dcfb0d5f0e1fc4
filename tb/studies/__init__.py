"""Questions answered with the layers below: tuning one plant, classical baselines, design
sweeps, synthesis figures, fault injection and Monte-Carlo mismatch."""
