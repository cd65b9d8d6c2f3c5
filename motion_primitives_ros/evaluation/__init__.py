"""The offline evaluator: the paper's protocol on a dataset bag (DESIGN §6, §9)."""
