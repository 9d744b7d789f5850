"""The single-image pose model (paper §3.3): template, training, render-and-compare inference."""
