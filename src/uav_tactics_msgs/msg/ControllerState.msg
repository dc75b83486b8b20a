# State of one UAV's MPC controller, published by /uav<i>/mpc_controller on /uav<i>/controller_state every
# MPC tick and at once on every change of mode or reason. NaN means "not applicable / unknown".

uint8 MODE_HOVER=0
uint8 MODE_FORMATION=1
uint8 MODE_BLENDING=2
uint8 MODE_ENCIRCLEMENT=3
uint8 MODE_FAILSAFE=4

uint8 REASON_NONE=0
uint8 REASON_ODOM_STALE=1
uint8 REASON_EMERGENCY_STOP=2
uint8 REASON_LANDING=3
uint8 REASON_LANDED=4
uint8 REASON_SOLVER_FAILED=5
uint8 REASON_BAD_INPUT=6

# stamp: the tick that produced this message (publisher's ROS clock); frame_id: world.
std_msgs/Header header

# This UAV's id (1-based).
uint16 uav_id

# MODE_*: what produces the setpoint now.
uint8 mode

# REASON_*: why the controller is in MODE_FAILSAFE (REASON_NONE outside it, except a transient solver failure,
# which is reported as REASON_SOLVER_FAILED while the fallback command is used).
uint8 reason

# Human-readable detail of the reason (empty when reason is REASON_NONE).
string failsafe_reason

# Blend factor lambda of the tactic switch (S-21): 0 = formation command only, 1 = encirclement command only.
float64 blend

# True when the QP of this MPC tick was solved to the requested accuracy.
bool solver_ok

# Solver status as text (e.g. "solved", "max_iter_reached", "not_run").
string solver_status

# Time of the QP vector update and solve of this MPC tick [us]; NaN when no QP ran.
float64 solve_time_us

# The full objective J (S-4 in formation, S-14 in encirclement and while blending), constant terms and slack
# penalties included, >= 0 [dimensionless]; NaN when no QP ran.
float64 cost

# Age of the newest own odometry used at this tick [s].
float64 state_age_s

# Horizontal distance to the target [m]; NaN outside encirclement and blending.
float64 radius_m

# Angular speed about the target, positive counter-clockwise [rad/s]; NaN outside encirclement and blending.
float64 angular_speed_radps

# Angular gap to the lead UAV of the ring, in [0, 2*pi) [rad]; NaN unless N_e >= 2.
float64 lead_gap_rad

# Angular gap to the lag UAV of the ring, in [0, 2*pi) [rad]; NaN unless N_e >= 2.
float64 lag_gap_rad

# Norm of (own position - reference position - desired separation) in x-y [m]; NaN outside formation.
float64 separation_error_m

# Number of UAVs in the encircling set used by this controller (itself included); 0 outside encirclement.
uint16 encircling_count

# Id of the formation reference UAV (predecessor in the chain); 0 for the chain head or outside formation.
uint16 reference_uav_id
