"""Workers: run one cohort of trials end to end on one device (docs/architecture.md)."""
