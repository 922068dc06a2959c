"""reference_ocp — direct-collocation ground truth for the infinite-horizon cost (11)."""
