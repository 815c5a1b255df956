// pihr Unity client — runtime (no UnityEngine). Positions are [x, y, z] in metres in the table
// frame (docs/protocol.md): origin at the table's corner, x to the right, y away from the user, z up.
using System;
using System.Globalization;
using Newtonsoft.Json.Linq;

namespace Pihr
{
    /// <summary>A point or vector in the table frame, in double precision (metres).</summary>
    public struct Vec3 : IEquatable<Vec3>
    {
        public readonly double X;
        public readonly double Y;
        public readonly double Z;

        public Vec3(double x, double y, double z)
        {
            X = x;
            Y = y;
            Z = z;
        }

        public static readonly Vec3 Zero = new Vec3(0.0, 0.0, 0.0);

        public static Vec3 operator +(Vec3 a, Vec3 b) { return new Vec3(a.X + b.X, a.Y + b.Y, a.Z + b.Z); }
        public static Vec3 operator -(Vec3 a, Vec3 b) { return new Vec3(a.X - b.X, a.Y - b.Y, a.Z - b.Z); }
        public static Vec3 operator -(Vec3 a) { return new Vec3(-a.X, -a.Y, -a.Z); }
        public static Vec3 operator *(double s, Vec3 a) { return new Vec3(s * a.X, s * a.Y, s * a.Z); }
        public static Vec3 operator *(Vec3 a, double s) { return new Vec3(s * a.X, s * a.Y, s * a.Z); }
        public static bool operator ==(Vec3 a, Vec3 b) { return a.Equals(b); }
        public static bool operator !=(Vec3 a, Vec3 b) { return !a.Equals(b); }

        /// <summary>The same point on the table plane (z = 0): pihr decides on x, y only.</summary>
        public Vec3 XY { get { return new Vec3(X, Y, 0.0); } }

        public double Length { get { return Math.Sqrt(X * X + Y * Y + Z * Z); } }

        public bool IsFinite
        {
            get { return !(double.IsNaN(X) || double.IsInfinity(X) || double.IsNaN(Y) || double.IsInfinity(Y) ||
                           double.IsNaN(Z) || double.IsInfinity(Z)); }
        }

        /// <summary>Distance on the table plane (x, y), as the server measures it.</summary>
        public static double DistanceXY(Vec3 a, Vec3 b)
        {
            double dx = a.X - b.X, dy = a.Y - b.Y;
            return Math.Sqrt(dx * dx + dy * dy);
        }

        public static double Distance(Vec3 a, Vec3 b) { return (a - b).Length; }

        /// <summary>The point a fraction <paramref name="f"/> of the way from a to b.</summary>
        public static Vec3 Lerp(Vec3 a, Vec3 b, double f)
        {
            return new Vec3(a.X + f * (b.X - a.X), a.Y + f * (b.Y - a.Y), a.Z + f * (b.Z - a.Z));
        }

        public JArray ToJArray()
        {
            return new JArray(X, Y, Z);
        }

        /// <summary>[x, y, z] (or [x, y], z = 0, as the scene file writes positions) from JSON.</summary>
        public static Vec3 FromToken(JToken token, string field)
        {
            JArray a = token as JArray;
            if (a == null || (a.Count != 3 && a.Count != 2))
                throw new ProtocolException(field + ": expected [x, y, z]");
            return new Vec3(Json.Number(a[0], field), Json.Number(a[1], field),
                            a.Count == 3 ? Json.Number(a[2], field) : 0.0);
        }

        public bool Equals(Vec3 other) { return X == other.X && Y == other.Y && Z == other.Z; }
        public override bool Equals(object obj) { return obj is Vec3 && Equals((Vec3)obj); }
        public override int GetHashCode() { return X.GetHashCode() ^ (Y.GetHashCode() * 397) ^ (Z.GetHashCode() * 7919); }

        public override string ToString()
        {
            return string.Format(CultureInfo.InvariantCulture, "[{0:R}, {1:R}, {2:R}]", X, Y, Z);
        }
    }

    /// <summary>
    /// The table frame and Unity's. The table frame is right-handed and z-up (x right, y away from
    /// the user, z up); Unity is left-handed and y-up (x right, y up, z forward). Expressed in the
    /// local space of a calibrated table-origin transform (its position on the table's corner, its
    /// +x along the table's x edge, its +z along the table's y edge, +y up, unit scale), a Unity
    /// point (ux, uy, uz) is the table point [ux, uz, uy]: swapping the second and third axes turns
    /// the left-handed y-up frame into the right-handed z-up one. The same swap maps back.
    /// </summary>
    public static class TableFrame
    {
        /// <summary>Table point from Unity coordinates local to the table-origin transform.</summary>
        public static Vec3 FromUnityLocal(double ux, double uy, double uz)
        {
            return new Vec3(ux, uz, uy);
        }

        /// <summary>Unity coordinates local to the table-origin transform from a table point (or vector).</summary>
        public static void ToUnityLocal(Vec3 p, out double ux, out double uy, out double uz)
        {
            ux = p.X;
            uy = p.Z;
            uz = p.Y;
        }
    }
}
