"""Parameter studies: grids of operating points, sweeps over them and their results."""
