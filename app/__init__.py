"""The foot-interface study station: web server, control loop, study records."""
