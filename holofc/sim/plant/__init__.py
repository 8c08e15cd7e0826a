"""The plant and the offline loop: model, actuators, sensors, realism, closed_loop."""
