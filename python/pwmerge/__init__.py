"""pwmerge from Python: merge banks of LoRA experts into one deployable policy.

The same library as the ``pwmerge`` command, in-process::

    import pwmerge
    report = pwmerge.static("ties", "bank/experts", "merged", base="bank/base", density=0.2)
    problems = pwmerge.verify("bank/base", "merged")          # [] when clean

    bank = pwmerge.Bank("bank/experts")
    router = pwmerge.Router(bank)                              # adaptive k, GR00T's scoring layers
    decision = router.route(context)                           # context: float32 [tokens, width]
    decision.selected, decision.weights

Every function takes the options of its command (``pwmerge static --help``), with keyword
arguments spelled as the flags without dashes (``out_rank=``, ``sign_method=``; ``lambda_=``
or ``**{"lambda": ...}`` for ``--lambda``), and returns the report ``--json`` prints. Errors
are ``pwmerge.Error`` subclasses (``pwmerge.errors``). Long calls release the GIL, and Ctrl-C
stops them with ``KeyboardInterrupt``, leaving nothing at the destination.
"""
from ._pwmerge import (  # noqa: F401
    Bank,
    Decision,
    Router,
    __version__,
    git_commit,
    inspect,
    methods,
    run,
    set_logging,
    static,
    verify,
)
from .errors import (  # noqa: F401
    ConfigError,
    DtypeError,
    Error,
    FormatError,
    InterfaceError,
    IoError,
    NumericError,
    ShapeError,
    UnsupportedError,
    UsageError,
)

__all__ = [
    "Bank", "Decision", "Router", "inspect", "methods", "run", "set_logging", "static", "verify",
    "Error", "ConfigError", "DtypeError", "FormatError", "InterfaceError", "IoError", "NumericError",
    "ShapeError", "UnsupportedError", "UsageError", "__version__", "git_commit",
]
