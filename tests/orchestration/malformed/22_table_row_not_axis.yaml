# expect: key 'table.rows': not an axis of this sweep
grid: {model.head.name: [mlp, cascade]}
metrics: [{name: epdms}]
table: {rows: [model.fusion.name]}
