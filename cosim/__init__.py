"""Co-simulation master, reference simulation and command line of ts-pdc-cosim."""
