"""hopper-fw: motor commands for the flight phase of a one-legged hopping robot."""

__version__ = "0.1.0"
