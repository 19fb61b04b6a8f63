"""The base station (Fig. 1, right): TVDRKF, Pure Pursuit, dual-rate controller and
controller trigger (the sans-IO cores) and the wall-clock process (:mod:`base_station.shell`)."""
