"""The built-in missions, installed as the resource package ``infer_bt.missions`` (found by name)."""
