"""Newton grasp-holding validation."""
