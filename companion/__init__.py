"""quadfleet's onboard software: pure control math, configuration and the per-drone process."""
