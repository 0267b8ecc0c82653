"""The truth a closed loop runs on: plants, the inverter and the sensor, and the scenarios that set them."""
