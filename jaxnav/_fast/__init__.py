"""Hot-path tricks, private: fast math for the controller and the scalariser that fuses its small-array work."""
