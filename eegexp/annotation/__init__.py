"""The annotation tool (paper 2.2, for real rigs): a local web page for the reference frame and the manual labels."""
