"""PSS: Principal Steering Subspaces for online adaptation of frozen generative robot policies.

Layers (imports flow one way):
    generators / data / envs  ->  steering / rl  ->  experiments / robot / cli
"""

__version__ = "0.1.0"

from pss.errors import PSSError

__all__ = ["PSSError", "__version__"]
