//! Rigid-body dynamics of the master (Quanser 2-DOF, α1..α5 of 4.13–4.16) and the slave (4.65), and their linearisation about an operating point (4.61–4.66). No control laws, no I/O.
