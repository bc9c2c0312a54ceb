%YAML:1.0
camera_matrix: { rows: 3 }
