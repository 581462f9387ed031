"""The behaviour tree: behaviours with typed ports, the node palette, and trees loaded from YAML or BT.CPP XML."""
