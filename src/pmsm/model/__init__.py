"""The drive model: parameters and their physical ranges, the motor's equations, the frame transforms."""
