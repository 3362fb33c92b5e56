"""fusionvo: self-supervised depth and ego-motion learning with RGB / inferred-depth fusion."""

__version__ = "0.1.0"
