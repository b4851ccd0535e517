"""PyBullet stand-ins for the RealAnt and Donkey car hardware, with ground truth and /clock."""
