"""Part B, the PGP slides' experiments: the planning evaluator, the PGP pipeline, reports and verdicts."""
