"""Hardware-in-the-loop plant simulator: plant, sensors, flight-controller emulator, rig."""
