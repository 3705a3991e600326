//! Poses from a motion-capture system, as its bridge publishes them on
//! `hcswarm/<swarm>/mocap/<body>/pose` ([`hcswarm_core::PoseMsg`]).
