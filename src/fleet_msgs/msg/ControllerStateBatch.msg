# <ns>/controller_state_batch: the controller states of consecutive lockstep ticks of one
# vehicle flown on board (its controller stepped by its dynamics node in one process),
# sent once per planner tick for the fleet's monitor: one delivery instead of one per tick.
# Each row holds the values of that tick's <ns>/controller_state message, which is still
# published on its own (fleet_msgs/ControllerState, the same field order).
# header.stamp: the first row's tick; row i is that tick + i sample times.
# header.frame_id: the body frame, <ns>/base_link.
std_msgs/Header header

# values per row: len(fsmc_controller.law.CONTROLLER_STATE_MESSAGE_FIELDS)
uint32 columns

# rows x columns values, row by row
float64[] values

# when each row's tick was answered: wall-clock seconds since the UNIX epoch
float64[] answered_at
