"""sitl_plant: a quadcopter attitude plant (3DR Solo by default) that speaks MAVLink."""
