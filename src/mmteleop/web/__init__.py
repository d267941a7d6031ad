"""The browser page (layer 6, viser): device, 3D view, page, the live master's page process, the demo."""
