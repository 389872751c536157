# /fleet/ack: how far one observer (a fleet run's monitor, with its recorder) holds every
# message of the fleet. A lockstep planner runs at most a bounded lag ahead of the slowest
# observer it has heard (fleet_common.lockstep.ObserverAcks).
# observer: which fleet run sends it, unique per orchestrator process (host:pid).
string observer
# held: the stamp of the newest planner tick up to which it holds every message.
builtin_interfaces/Time held
