"""The paper's experiments (Fig. 6 block sorting, §V-B pouring), run through the public API only."""
