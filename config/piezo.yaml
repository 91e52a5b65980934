trajectory: {ros__parameters: {}}
