"""ACAS Xu research networks (Katz et al., CAV 2017; CC BY 4.0): loader, evaluator, geometry.

The network files are read from an external folder (see :func:`network_dir`), never from this
repository.
"""
from .geometry import FT_PER_M, M_PER_FT, acas_inputs, wrap_pi
from .nnet import (
    ADVISORIES,
    ENV_VAR,
    TAUS_S,
    TURN_RATES_DEG,
    NetworkBank,
    NNet,
    NNetFormatError,
    load_nnet,
    network_dir,
    network_filename,
)

__all__ = [
    "ADVISORIES",
    "ENV_VAR",
    "TAUS_S",
    "TURN_RATES_DEG",
    "NetworkBank",
    "NNet",
    "NNetFormatError",
    "load_nnet",
    "network_dir",
    "network_filename",
    "FT_PER_M",
    "M_PER_FT",
    "acas_inputs",
    "wrap_pi",
]
