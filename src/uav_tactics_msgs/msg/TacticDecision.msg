# One UAV's tactic decision, published by /uav<i>/tactic_decision on /uav<i>/tactic every decision tick.
# Read by this UAV's mpc_controller (tactic and target estimate), by the other UAVs' decision nodes (capacity
# rule) and controllers (formation chain, encircling set). NaN means "unknown / not applicable".

uint8 FORMATION=0
uint8 ENCIRCLEMENT=1

# stamp: the decision tick this message answers (publisher's ROS clock; sim time in simulation).
# frame_id: world (ENU, metres) for every position and velocity below.
std_msgs/Header header

# This UAV's id (1-based; UAV1 is the formation leader).
uint16 uav_id

# The tactic this UAV executes (FORMATION or ENCIRCLEMENT), after the capacity rule and the switch gate.
uint8 tactic

# When this UAV started executing `tactic` (the switch time t_s of the blend for ENCIRCLEMENT) [ROS time].
builtin_interfaces/Time tactic_since

# fuzzy_output >= 0.5: this UAV's fuzzy controller wants to encircle (false when no target is known).
bool wish

# This UAV's position at header.stamp [m, world]; used for the capacity rule and radius checks. Never NaN.
geometry_msgs/Point position

# Fuzzy controller output: sum over the 45 rules of phi_l * a_l, in [0, 1]; NaN when no target is known.
float64 fuzzy_output

# True when an accepted, not yet timed-out target estimate exists.
bool target_known

# Id of the target the estimate below belongs to (1-based); 0 when no target is known.
uint16 target_id

# Threat level epsilon of the target, in [0, 1]; NaN when no target is known.
float64 threat

# Importance eta of the target, in [0, 1]; NaN when no target is known.
float64 importance

# Horizontal (x-y) distance from this UAV to the target estimate [m]; NaN when unknown.
float64 distance_m

# The accepted target estimate [m, world]; all components NaN when unknown.
geometry_msgs/Point target_position

# Target velocity estimate [m/s, world]; zero for a stationary target; all components NaN when unknown.
geometry_msgs/Vector3 target_velocity

# When that target estimate was sensed (the sender's stamp) [ROS time]; zero when unknown.
builtin_interfaces/Time target_stamp

# Number of UAVs currently executing ENCIRCLEMENT on this target as this node sees them (itself included).
uint16 encircling_count

# The target's encirclement capacity (max_encirclers of the scenario); 0 when no target is known.
uint16 capacity
