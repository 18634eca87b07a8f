"""The graph's interfaces, ROS-free (layer 3, beside control): topic names, message layouts
and the diagnostics vector (`messages`), and the 1 kHz messages as CDR bytes to and from
numpy (`wire`). May import `core` only."""
