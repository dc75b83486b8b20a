# Identified per-axis Qball-X4 position-loop models (SPEC §1.3, S-1):
#   x'' = -a_x x - b_x x' + k_x X_d,   y'' = -a_y y - b_y y' + k_y Y_d
# in physical coordinates (m, m/s), with (X_d, Y_d) the position set-point of the low-level loop.
# R1 (default): the printed A rows read in MATLAB companion order (DC gains 1.029 / 1.000).
# literal: the A matrix as printed (DC gains 0.673 / 0.357). R2: literal A with unit DC gain.
# altitude_tau_s is not in the paper: a first-order altitude response z' = (z_d - z) / tau is assumed.
format_version: 1
default: R1
models:
  R1:
    a_x: 1.70
    b_x: 2.60
    k_x: 1.75
    a_y: 0.50
    b_y: 1.40
    k_y: 0.50
    altitude_tau_s: 1.0
  literal:
    a_x: 2.60
    b_x: 1.70
    k_x: 1.75
    a_y: 1.40
    b_y: 0.50
    k_y: 0.50
    altitude_tau_s: 1.0
  R2:
    a_x: 2.60
    b_x: 1.70
    k_x: 2.60
    a_y: 1.40
    b_y: 0.50
    k_y: 1.40
    altitude_tau_s: 1.0
