"""Factor families over the body model (imported as egograph.factors)."""
