"""Recovery primitives: the action buffer behind backtracking (macro-action choice arrives with the executive)."""
