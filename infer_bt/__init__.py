"""infer-bt: InFeR failure-resilient learned visual navigation as a py_trees mission executive."""

__version__ = "0.1.0"
