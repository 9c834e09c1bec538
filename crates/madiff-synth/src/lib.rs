//! A synthetic egocentric world: rendered reaching clips with true homographies, written in the EgoPAT3D-DT layout.
