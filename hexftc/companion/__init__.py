"""The companion computer (the paper's Gumstix role): the process, its parameters, its factory
and the kernel warm-up. Imports the controller core and the MAVLink layer, never `sitl`."""
