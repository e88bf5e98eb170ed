"""Rig backends on a CAN bus: DBC frames (`can`) and CANopen devices (`canopen`)."""
