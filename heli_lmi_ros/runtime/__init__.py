"""The cores the nodes wrap: the control law, the controller, the watchdog, engagement, the plant."""
