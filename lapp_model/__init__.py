"""LACO: the language-conditioned collision function (token encoders, network, predictors)."""
