"""RealAnt hardware nodes, camera perception (ArUco pose), calibration and parameter files."""
