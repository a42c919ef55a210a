"""The fsm: the waiting/tracking/striking/recovery state machine (machine.py), pure and clocked by its caller."""
