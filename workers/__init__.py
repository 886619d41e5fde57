"""Workers: run one cohort of trials end to end on one device (DESIGN §3-5)."""
