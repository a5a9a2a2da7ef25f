"""usv-autopilot onboard software: pure control core and thin I/O adapters."""
