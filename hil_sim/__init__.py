"""crankfish hardware-in-the-loop simulator: servo bus and IMU emulators, and the fish plant."""
