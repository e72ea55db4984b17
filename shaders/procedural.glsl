// procedural.glsl — provides procedural_texture(kind, st, p0, p1, color_a, color_b): the radial, checker,
// bricks and wood textures as RGBA in [0, 1]; expects st already multiplied by the texture's scale and the
// parameters packed by glpipe.procedural.pack_params. glpipe/procedural.py mirrors it bit for bit on llvmpipe.

// kinds: 1 radial, 2 checker, 3 bricks, 4 wood
//   radial:  p0.x radius, p0.y outside value
//   checker: (colours only)
//   bricks:  p0.x brick width, p0.y brick height, p0.z mortar width (all in scaled st units)
//   wood:    p0.xy ring centre, p0.z ring count, p0.w wobble
//   p1:      reserved (zeros)
//
// Exactness: only +, -, *, /, sqrt, floor, fract, min, mix, smoothstep, comparisons and integer ops are
// used. The arithmetic ones are correctly rounded IEEE float32 on llvmpipe (fract(x) is exactly
// x - floor(x), so fract of a tiny negative number is 1.0), and Mesa 22.3 / LLVM 15 llvmpipe does NOT
// contract a*b+c into a fused multiply-add (it lowers every ffma). mix(a, b, v) is gallivm's lerp,
// a + (b - a) * v, and smoothstep(0.0, 1.0, x) Mesa's t * (t * (3 - 2 t)) with t = clamp(x, 0, 1); the CPU
// model of user GLSL computes both as the driver does (reference/glsl/builtins.py). llvmpipe also
// flushes subnormal operands and results to zero (DAZ/FTZ: floor(-1e-45) is 0 here); the NumPy mirror
// flushes them too. Keep each expression's evaluation order as it is written here: the NumPy mirror
// evaluates the same operations in the same order. No pow() or transcendental functions: gallivm's
// polynomials for them are not a mirror's plain NumPy.

vec3 _proc_blend(vec3 a, vec3 b, float v)
{
    return mix(a, b, v);
}

// The lecture's tex(s, t): r = distance to the cell's centre; 1 - r/radius inside, `outside` beyond.
vec3 _proc_radial(vec2 st, vec4 p0, vec3 color_a, vec3 color_b)
{
    vec2 f = fract(st);                         // repeats once per unit of scaled st
    float ds = f.x - 0.5;
    float dt = f.y - 0.5;
    float r = sqrt(ds * ds + dt * dt);
    float value = (r < p0.x) ? 1.0 - r / p0.x : p0.y;
    return _proc_blend(color_b, color_a, value);
}

// Unit cells; the parity of floor(s) + floor(t), taken with integers, picks the colour.
vec3 _proc_checker(vec2 st, vec3 color_a, vec3 color_b)
{
    ivec2 cell = ivec2(floor(st));
    return (((cell.x + cell.y) & 1) == 0) ? color_a : color_b;
}

// Rows of bricks brick_width x brick_height, odd rows shifted by half a brick; each cell has a mortar
// joint of width `mortar` along its left and its bottom edge.
vec3 _proc_bricks(vec2 st, vec4 p0, vec3 color_a, vec3 color_b)
{
    float y = st.y / p0.y;
    float row = floor(y);
    float x = st.x / p0.x;
    if ((int(row) & 1) == 1)
        x = x + 0.5;
    float bx = fract(x) * p0.x;                 // position inside the brick, in st units
    float by = (y - row) * p0.y;
    return (bx < p0.z || by < p0.z) ? color_b : color_a;
}

// Concentric rings around the centre, bent by a polynomial wobble; dark at each ring boundary, light
// in the middle of a ring, with a smoothstep blend in between. Repeats once per unit of st.
vec3 _proc_wood(vec2 st, vec4 p0, vec3 color_a, vec3 color_b)
{
    vec2 f = fract(st);
    float dx = f.x - p0.x;
    float dy = f.y - p0.y;
    float r = sqrt(dx * dx + dy * dy);
    // u (1 - u) (2u - 1) is a one-period, sine-like cubic on [0, 1], zero at 0, 1/2 and 1 (so the
    // wobble vanishes on the tile's edges), extreme ±1/(6 sqrt 3); times 5.1875 (83/16, exact in
    // binary; 3 sqrt 3 = 5.196) the sum of the s and t terms peaks at ±0.998, so `wobble` is about the
    // largest radial displacement in st units.
    float ws = f.x * (1.0 - f.x) * (2.0 * f.x - 1.0);
    float wt = f.y * (1.0 - f.y) * (2.0 * f.y - 1.0);
    float rb = r + p0.w * 5.1875 * (ws + wt);
    float ring = rb * p0.z;
    float x = fract(ring);                      // position across the ring, [0, 1)
    float tri = 2.0 * min(x, 1.0 - x);          // 0 at the ring boundary, 1 mid-ring
    float value = smoothstep(0.0, 1.0, tri);
    return _proc_blend(color_b, color_a, value);
}

vec4 procedural_texture(int kind, vec2 st, vec4 p0, vec4 p1, vec3 color_a, vec3 color_b)
{
    vec3 c;
    if (kind == 1)
        c = _proc_radial(st, p0, color_a, color_b);
    else if (kind == 2)
        c = _proc_checker(st, color_a, color_b);
    else if (kind == 3)
        c = _proc_bricks(st, p0, color_a, color_b);
    else if (kind == 4)
        c = _proc_wood(st, p0, color_a, color_b);
    else
        c = vec3(1.0, 0.0, 1.0);                // unknown kind: magenta, impossible to miss
    return vec4(c, 1.0);
}
