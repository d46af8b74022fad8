"""slam: marker detection, the iSAM2 estimator, the live pose service and offline map building."""
