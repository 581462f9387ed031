"""The built-in behaviour trees, installed as the resource package ``infer_bt.trees`` (found by name)."""
