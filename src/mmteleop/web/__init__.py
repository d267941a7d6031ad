"""The browser page (layer 6, viser): device, 3D view, the live master's page, the demo."""
