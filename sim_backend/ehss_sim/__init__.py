"""The simulated plant and rig, the CAN/CANopen rig emulators and the offline studies."""
