//! crossvs-servo.
