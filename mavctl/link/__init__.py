"""MAVLink link layer: codec (the only pymavlink import), sans-I/O session, UDP."""
