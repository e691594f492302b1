delimiter: "|"
columns: {time: 1, elevator: 2, pitch: 3, depth: 4}
