"""Control: contact mechanics, tactile contact-state controllers, manipulation primitives,
placement-graph planning (tactile dexterity) and the pusher-slider hybrid MPC."""
