"""The rig side: the ESP32 serial protocol, the serial link, a virtual rig on a pty, recordings."""
