"""LACO: the language-conditioned collision function (token encoders, network, predictors).

``lapp_model.load(dir)`` rebuilds an exported model without Lightning; heavy modules are
imported on first use so ``import lapp_model`` stays cheap.
"""


def load(path, device="cpu"):
    """Load an exported LACO model directory (see ``lapp_model.export``)."""
    from lapp_model.export import load as _load

    return _load(path, device)


__all__ = ["load"]
